# Images: JPEG and PNG on libjpeg-turbo and libpng, and the header of an uploaded image.
find_package(PkgConfig REQUIRED)
pkg_check_modules(TURBOJPEG REQUIRED IMPORTED_TARGET libturbojpeg)
pkg_check_modules(LIBPNG REQUIRED IMPORTED_TARGET libpng)

piazza_add_library(piazza_image
  SOURCES
    codec.cc
    image_header.cc
  PUBLIC
    piazza_util
    opencv_core
  PRIVATE
    PkgConfig::TURBOJPEG
    PkgConfig::LIBPNG
)

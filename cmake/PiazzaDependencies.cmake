# Every third-party package Piazza uses, found in one place. All of them come from
# Debian 12 packages installed by packaging/install-deps.sh.

find_package(Threads REQUIRED)
find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(OpenCV 4.6 REQUIRED COMPONENTS core imgproc imgcodecs features2d calib3d videoio)
find_package(Ceres 2.1 REQUIRED)
find_package(spdlog REQUIRED)
find_package(nlohmann_json 3 REQUIRED)
find_package(CLI11 REQUIRED)
# Boost.Asio and Boost.Beast are header-only; the network layer (net/) alone uses them.
find_package(Boost 1.74 REQUIRED)
find_package(OpenSSL 3 REQUIRED)  # TLS for the hub (net/tls.cc)

# --- Qt6, VTK and PCL in one program -------------------------------------------------
# Trap 1: VTK 9.1's CMake config wants MPI::MPI_C, which needs the C language enabled
# (done in project()) and MPI found before VTK.
find_package(MPI REQUIRED COMPONENTS C)

find_package(Qt6 6.4 REQUIRED COMPONENTS Core Gui Widgets OpenGL OpenGLWidgets Test)

# Only the VTK modules Piazza renders with are named; never ${VTK_LIBRARIES}, which holds
# VTK::GUISupportQt, a Qt5 widget on Debian.
set(PIAZZA_VTK_COMPONENTS CommonCore CommonDataModel CommonColor FiltersSources
    InteractionStyle InteractionWidgets RenderingCore RenderingOpenGL2 RenderingFreeType RenderingAnnotation IOImage IOPLY FiltersCore)
find_package(VTK 9.1 REQUIRED COMPONENTS ${PIAZZA_VTK_COMPONENTS})
set(PIAZZA_VTK_TARGETS "")
foreach(_component IN LISTS PIAZZA_VTK_COMPONENTS)
  list(APPEND PIAZZA_VTK_TARGETS VTK::${_component})
endforeach()

# Trap 2: PCL's targets (pcl_features and everything built on it) carry every VTK target
# in INTERFACE_LINK_LIBRARIES, including VTK::GUISupportQt, built for Qt5. Linking them
# next to Qt6 stops CMake ("INTERFACE_QT_MAJOR_VERSION of Qt5::Core does not agree").
# The PCL libraries Piazza uses need no VTK at run time, so strip VTK::* from every
# pcl_* target right after finding PCL.
find_package(PCL 1.13 REQUIRED COMPONENTS common kdtree search octree features registration filters io surface)
# PCL also creates targets for its internal dependencies (pcl_2d, ...) that are not in
# PCL_LIBRARIES, so walk every imported pcl_* target of this directory.
get_directory_property(_imported_targets IMPORTED_TARGETS)
list(FILTER _imported_targets INCLUDE REGEX "^pcl_")
foreach(_pcl_target IN LISTS _imported_targets)
  if(TARGET ${_pcl_target})
    get_target_property(_pcl_links ${_pcl_target} INTERFACE_LINK_LIBRARIES)
    if(_pcl_links)
      list(FILTER _pcl_links EXCLUDE REGEX "^VTK::")
      set_target_properties(${_pcl_target} PROPERTIES INTERFACE_LINK_LIBRARIES "${_pcl_links}")
    endif()
  endif()
endforeach()
set(PIAZZA_PCL_TARGETS pcl_common pcl_kdtree pcl_search pcl_registration pcl_filters)

if(PIAZZA_BUILD_TESTS)
  find_package(GTest 1.12 REQUIRED)
  include(GoogleTest)
  find_package(benchmark 1.7 QUIET)
endif()

find_program(PIAZZA_COLMAP_EXECUTABLE colmap)
find_program(PIAZZA_CLOUDCOMPARE_EXECUTABLE CloudCompare)

# The shared datasets live beside the project (../shared/datasets); tests skip cleanly
# when the folder is absent.
get_filename_component(PIAZZA_DATASETS_DIR "${PROJECT_SOURCE_DIR}/../shared/datasets" ABSOLUTE)

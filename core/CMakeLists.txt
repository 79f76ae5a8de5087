# The core: no Qt, VTK or Asio anywhere below this folder.
add_subdirectory(util)
add_subdirectory(geometry)
add_subdirectory(scene)
add_subdirectory(synthetic)

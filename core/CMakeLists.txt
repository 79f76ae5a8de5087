# The core: no Qt, VTK or Asio anywhere below this folder.
add_subdirectory(util)
add_subdirectory(geometry)
add_subdirectory(scene)
add_subdirectory(features)
add_subdirectory(synthetic)
add_subdirectory(capture)
add_subdirectory(sfm)
add_subdirectory(hub)

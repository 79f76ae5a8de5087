# Survey clouds (LAS, PLY, text), alignment with scale, M3C2 distances and cleanup.
piazza_add_library(piazza_compare
  SOURCES
    alignment.cc
    cleanup.cc
    cloud_io.cc
    las_io.cc
    m3c2.cc
    spatial_index.cc
    workflows.cc
  PUBLIC
    piazza_scene
    piazza_geometry
    piazza_util
    Eigen3::Eigen
)

# Benchmarks (Google Benchmark). Not part of ctest: speed is measured here and recorded in
# docs/benchmarks.md, never asserted by unit tests.
if(NOT benchmark_FOUND)
  message(STATUS "Google Benchmark not found: benchmarks are not built")
  return()
endif()
piazza_add_executable(bench_foundation
  SOURCES bench_foundation.cc
  LIBS piazza_synthetic piazza_scene benchmark::benchmark)
piazza_add_executable(hub_ingest_bench
  SOURCES hub_ingest_bench.cc
  LIBS piazza_net piazza_hub opencv_imgcodecs opencv_imgproc)
piazza_add_executable(render_bench
  SOURCES render_bench.cc
  LIBS piazza_ui Qt6::Widgets benchmark::benchmark)
piazza_add_executable(features_bench
  SOURCES features_bench.cc
  LIBS piazza_features piazza_synthetic benchmark::benchmark)
piazza_add_executable(ba_bench
  SOURCES ba_bench.cc
  LIBS piazza_sfm benchmark::benchmark)
piazza_add_executable(compare_bench
  SOURCES compare_bench.cc
  LIBS piazza_compare benchmark::benchmark)
piazza_add_executable(dense_bench
  SOURCES dense_bench.cc
  LIBS piazza_dense piazza_synthetic opencv_imgproc)

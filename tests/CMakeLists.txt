# Unit tests per module, the Qt6 + VTK + PCL link check and command-line tests.
# Tests that read ../shared/datasets skip (GTEST_SKIP) when it is absent.

piazza_add_gtest(util_test SOURCES util/util_test.cc LIBS piazza_util LABELS unit)
piazza_add_gtest(image_test
  SOURCES image/image_test.cc
  LIBS piazza_image piazza_capture opencv_imgcodecs opencv_imgproc
  LABELS unit)
add_dependencies(image_test piazza_video)
piazza_add_gtest(geometry_test SOURCES geometry/geometry_test.cc LIBS piazza_geometry LABELS unit)
piazza_add_gtest(scene_test
  SOURCES
    scene/colmap_io_test.cc
    scene/exif_test.cc
    scene/model_comparison_test.cc
    scene/ply_io_test.cc
    scene/reconstruction_test.cc
    scene/test_paths.h
  LIBS piazza_scene
  LABELS unit)
target_compile_definitions(scene_test PRIVATE
  PIAZZA_COLMAP_EXECUTABLE="${PIAZZA_COLMAP_EXECUTABLE}")
piazza_add_gtest(compare_test
  SOURCES compare/compare_test.cc
  LIBS piazza_compare
  LABELS unit)
target_compile_definitions(compare_test PRIVATE
  PIAZZA_CLOUDCOMPARE_EXECUTABLE="${PIAZZA_CLOUDCOMPARE_EXECUTABLE}")
piazza_add_gtest(synthetic_test
  SOURCES synthetic/synthetic_test.cc
  LIBS piazza_synthetic opencv_features2d opencv_imgcodecs
  LABELS unit)
piazza_add_gtest(features_test
  SOURCES features/features_test.cc
  LIBS piazza_features piazza_synthetic
  LABELS unit)

piazza_add_gtest(sfm_test
  SOURCES sfm/sfm_test.cc sfm/sfm_test_util.h
  LIBS piazza_sfm piazza_synthetic opencv_imgcodecs
  LABELS sfm)

piazza_add_gtest(capture_test
  SOURCES capture/capture_test.cc
  LIBS piazza_capture opencv_imgproc
  LABELS unit)
piazza_add_gtest(hub_test
  SOURCES hub/hub_store_test.cc hub/hub_api_test.cc hub/model_wire_test.cc hub/inspection_test.cc
  LIBS piazza_net piazza_hub piazza_compare piazza_synthetic opencv_imgcodecs opencv_imgproc
  LABELS hub)
# The route table is checked against the API's description.
target_compile_definitions(hub_test PRIVATE
  PIAZZA_OPENAPI_YAML="${PROJECT_SOURCE_DIR}/docs/openapi.yaml")
piazza_add_gtest(hub_e2e_test SERIAL
  SOURCES e2e/hub_e2e_test.cc
  LIBS piazza_net piazza_scene
  LABELS e2e)
target_compile_definitions(hub_e2e_test PRIVATE PIAZZA_EXECUTABLE="$<TARGET_FILE:piazza>")
add_dependencies(hub_e2e_test piazza)

add_subdirectory(bench)
add_subdirectory(link_check)
add_subdirectory(cli)
add_subdirectory(ui)
piazza_add_gtest(dense_test
  SOURCES dense/dense_test.cc
  LIBS piazza_dense piazza_compare piazza_synthetic opencv_imgcodecs opencv_imgproc
  LABELS dense)
target_compile_definitions(dense_test PRIVATE
  PIAZZA_COLMAP_EXECUTABLE="${PIAZZA_COLMAP_EXECUTABLE}")

# The hub's web pages in headless Chromium with a fake camera (tests/web).
if(PIAZZA_WEB)
  add_test(NAME web.capture_page
    COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/web/run_capture_page_test.sh $<TARGET_FILE:piazza>
            ${CMAKE_BINARY_DIR}/web-packages ${CMAKE_CURRENT_BINARY_DIR}/web-capture-page)
  set_tests_properties(web.capture_page PROPERTIES LABELS web TIMEOUT 900 SKIP_RETURN_CODE 77
                       RUN_SERIAL TRUE)
endif()

# The .deb: made by cpack, unpacked into a folder, its unit's command line started and a
# phone streamed into it over TLS (tests/packaging/deb_install_test.sh).
add_test(NAME packaging.deb_install
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/packaging/deb_install_test.sh ${PROJECT_BINARY_DIR}
          ${CMAKE_CURRENT_BINARY_DIR}/deb_install)
set_tests_properties(packaging.deb_install PROPERTIES LABELS packaging TIMEOUT 900 RUN_SERIAL ON)

# Writes the checkpoint seed of tests/fuzz/corpus/fuzz_checkpoint (a tool, not a test).
add_executable(make_checkpoint_seed fuzz/make_checkpoint_seed.cc)
target_compile_options(make_checkpoint_seed PRIVATE ${PIAZZA_WARNING_FLAGS})
target_link_libraries(make_checkpoint_seed PRIVATE piazza_sfm piazza_synthetic)

# `piazza dense` end to end on a small synthetic capture: the workspace in COLMAP's layout,
# the fused cloud, a rerun that reuses the maps, `reconstruct --dense`, and bad input.
include(${CMAKE_CURRENT_LIST_DIR}/cli_helpers.cmake)

file(REMOVE_RECURSE ${WORK_DIR})
file(MAKE_DIRECTORY ${WORK_DIR})
run(${WORK_DIR} ${PIAZZA} synth --output scene --devices 2 --frames 5 --arc 60 --no-depth)

run(${WORK_DIR} ${PIAZZA} dense --sparse scene/sparse --images scene/images --output ws
    --max-image-size 240)
if(NOT output MATCHES "depth maps 10 of 10 views \\(0 reused\\)")
  message(FATAL_ERROR "unexpected summary:\n${output}")
endif()
if(NOT output MATCHES "fused ([0-9]+) points")
  message(FATAL_ERROR "no fused point count:\n${output}")
endif()
if(CMAKE_MATCH_1 LESS 2000)
  message(FATAL_ERROR "only ${CMAKE_MATCH_1} fused points")
endif()
if(NOT output MATCHES "photometric depth maps: 10/10")
  message(FATAL_ERROR "no progress lines:\n${output}")
endif()
foreach(file ws/dense.ply ws/sparse/cameras.bin ws/stereo/patch-match.cfg ws/stereo/fusion.cfg
        ws/images/phone1/frame_0000.jpg
        ws/stereo/depth_maps/phone1/frame_0000.jpg.geometric.bin
        ws/stereo/normal_maps/phone1/frame_0000.jpg.geometric.bin
        ws/stereo/depth_maps/phone2/frame_0004.jpg.photometric.bin)
  if(NOT EXISTS ${WORK_DIR}/${file})
    message(FATAL_ERROR "missing ${file}")
  endif()
endforeach()

# A rerun with the same model and options computes nothing again.
run(${WORK_DIR} ${PIAZZA} dense --sparse scene/sparse --images scene/images --output ws
    --max-image-size 240)
if(NOT output MATCHES "\\(10 reused\\)")
  message(FATAL_ERROR "the rerun did not reuse the maps:\n${output}")
endif()

# reconstruct --dense: the sparse model, then the dense cloud next to it.
run(${WORK_DIR} ${PIAZZA} reconstruct --images scene/images --output rec --dense
    --dense-max-image-size 200)
if(NOT EXISTS ${WORK_DIR}/rec/dense/dense.ply)
  message(FATAL_ERROR "reconstruct --dense wrote no rec/dense/dense.ply:\n${output}")
endif()

# Bad input: clear messages, non-zero exits.
expect_failure(${WORK_DIR} "image folder not found"
               ${PIAZZA} dense --sparse scene/sparse --images nowhere --output bad)
expect_failure(${WORK_DIR} "no COLMAP model"
               ${PIAZZA} dense --sparse nowhere --images scene/images --output bad)
file(RENAME ${WORK_DIR}/scene/images/phone2/frame_0003.jpg ${WORK_DIR}/moved.jpg)
expect_failure(${WORK_DIR} "phone2/frame_0003.jpg: image of the model not found"
               ${PIAZZA} dense --sparse scene/sparse --images scene/images --output bad)
file(WRITE ${WORK_DIR}/scene/images/phone2/frame_0003.jpg "not a jpeg")
expect_failure(${WORK_DIR} "phone2/frame_0003.jpg: neither a JPEG nor a PNG image"
               ${PIAZZA} dense --sparse scene/sparse --images scene/images --output bad)
if(EXISTS ${WORK_DIR}/bad/dense.ply)
  message(FATAL_ERROR "a failed run left a cloud")
endif()
file(REMOVE_RECURSE ${WORK_DIR})

# `piazza reconstruct` on a folder given by its bare name, with a trailing slash and as
# "./name": frames are named after the folder ("phone1/frame_0000.jpg") and the run
# registers them (it once stopped at the first frame with an empty name).
include(${CMAKE_CURRENT_LIST_DIR}/cli_helpers.cmake)

file(REMOVE_RECURSE ${WORK_DIR})
file(MAKE_DIRECTORY ${WORK_DIR})
run(${WORK_DIR} ${PIAZZA} synth --output scene --devices 1 --frames 8 --arc 40 --seed 3 --no-depth)
# From inside the images folder: "phone1" has no parent folder in the path as given.
foreach(folder phone1 phone1/ ./phone1)
  run(${WORK_DIR}/scene/images ${PIAZZA} reconstruct --images ${folder} --output ../../out --force)
  if(NOT output MATCHES "registered ([5-8]) of 8 images")
    message(FATAL_ERROR "--images ${folder}: expected most of 8 frames registered:\n${output}")
  endif()
  file(READ ${WORK_DIR}/out/report.json report)
  if(NOT report MATCHES "\"phone1/frame_0000.jpg\"")
    message(FATAL_ERROR "--images ${folder}: frames not named after the folder:\n${report}")
  endif()
endforeach()

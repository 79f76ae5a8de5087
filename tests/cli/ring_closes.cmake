# A phone walking a full ring around an object (36 frames 10 deg apart, no focal length
# given): every frame registers and every pose is right after a similarity alignment, worst
# case bounded (rotation and camera centre). Taking in a background adjustment used to leave
# such a ring with 0.2 px residuals and camera centres up to 27 % of the ring off.
include(${CMAKE_CURRENT_LIST_DIR}/cli_helpers.cmake)

file(REMOVE_RECURSE ${WORK_DIR})
file(MAKE_DIRECTORY ${WORK_DIR})
run(${WORK_DIR} ${PIAZZA} synth --output ring --preset object --devices 1 --frames 36 --arc 360
    --no-depth)
run(${WORK_DIR} ${PIAZZA} reconstruct --images ring/images/phone1 --output out)
if(NOT output MATCHES "registered 36 of 36 images")
  message(FATAL_ERROR "expected all 36 frames registered:\n${output}")
endif()
run(${WORK_DIR} ${PIAZZA} evaluate --model out/sparse --reference ring/sparse)
message(STATUS "${output}")
string(REGEX MATCH "rotation error: median ([0-9.]+) deg, max ([0-9.]+) deg" match "${output}")
if(NOT match)
  message(FATAL_ERROR "no rotation errors in:\n${output}")
endif()
set(max_rotation ${CMAKE_MATCH_2})
string(REGEX MATCH "centre error: median [0-9.e+-]+ \\(([0-9.]+) % of the spread\\), max [0-9.e+-]+ \\(([0-9.]+) %\\)"
       match "${output}")
if(NOT match)
  message(FATAL_ERROR "no centre errors in:\n${output}")
endif()
set(max_centre ${CMAKE_MATCH_2})
# Tolerances: 0.43 deg and 0.16 % when written (colmap: 0.41 deg, 0.15 %).
if(max_rotation GREATER 0.6)
  message(FATAL_ERROR "a pose is ${max_rotation} deg off (at most 0.6)")
endif()
if(max_centre GREATER 0.5)
  message(FATAL_ERROR "a camera centre is ${max_centre} % of the spread off (at most 0.5)")
endif()

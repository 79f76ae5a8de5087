# `piazza compare`, `align` and `clean` on small clouds written here, with paths relative to
# the working directory, plus their refusals of bad input.
include(${CMAKE_CURRENT_LIST_DIR}/cli_helpers.cmake)

file(REMOVE_RECURSE ${WORK_DIR})
file(MAKE_DIRECTORY ${WORK_DIR})

# Two epochs of a plane 10 cm apart (integer grid in centimetres, written in metres), and a
# bumpy surface with a copy scaled by 2 and moved by (10, 0, 0) for the alignment.
set(t1 "X,Y,Z\n")
set(t2 "")
set(surface "")
set(moved "")
foreach(x RANGE -10 10)
  foreach(y RANGE -10 10)
    math(EXPR z "(${x} * ${x} + 3 * ${y} + ${x} * ${y}) % 7")
    math(EXPR mx "2 * ${x} + 10")
    math(EXPR my "2 * ${y}")
    math(EXPR mz "2 * ${z}")
    string(APPEND t1 "${x},${y},3.5\n")
    string(APPEND t2 "${x} ${y} 3.4\n")
    string(APPEND surface "${x} ${y} ${z}\n")
    string(APPEND moved "${mx} ${my} ${mz}\n")
  endforeach()
endforeach()
file(WRITE ${WORK_DIR}/t1.csv "${t1}")
file(WRITE ${WORK_DIR}/t2.xyz "${t2}")
file(WRITE ${WORK_DIR}/surface.xyz "${surface}")
file(WRITE ${WORK_DIR}/moved.xyz "${moved}")
# Three exact pairs (moved -> surface), as a user would pick them.
file(WRITE ${WORK_DIR}/pairs.txt "x y z X Y Z\n-10 -20 6 -10 -10 3\n30 -20 6 10 -10 3\n10 20 8 0 10 4\n")

run(${WORK_DIR} ${PIAZZA} compare --reference t1.csv --compared t2.xyz --normal-diameter 4
    --projection-diameter 3 --max-depth 1 --output m3c2.ply --csv m3c2.csv)
if(NOT output MATCHES "with a distance 441 \\(100.0 %\\)" OR NOT output MATCHES "mean -0.1[ ,]")
  message(FATAL_ERROR "compare: expected 441 distances of -0.1:\n${output}")
endif()
file(STRINGS ${WORK_DIR}/m3c2.csv header LIMIT_COUNT 1)
if(NOT header STREQUAL "x,y,z,M3C2 distance,distance uncertainty,significant change,Npoints_cloud1,Npoints_cloud2,STD_cloud1,STD_cloud2,NormalX,NormalY,NormalZ")
  message(FATAL_ERROR "compare: unexpected CSV header: ${header}")
endif()
# The same with radii and a cylinder half-length: the same figures.
run(${WORK_DIR} ${PIAZZA} compare --reference t1.csv --compared t2.xyz --normal-radius 2
    --cylinder-radius 1.5 --cylinder-half-length 1 --output m3c2_radii.csv)
if(NOT output MATCHES "with a distance 441 \\(100.0 %\\)")
  message(FATAL_ERROR "compare with radii:\n${output}")
endif()
expect_failure(${WORK_DIR} "exists; pass --force" ${PIAZZA} compare --reference t1.csv
    --compared t2.xyz --normal-radius 2 --cylinder-radius 1.5 --cylinder-half-length 1
    --output m3c2.ply)
expect_failure(${WORK_DIR} "normal-radius or --normal-diameter" ${PIAZZA} compare
    --reference t1.csv --compared t2.xyz --cylinder-radius 1 --max-depth 1 --output x.ply)
expect_failure(${WORK_DIR} "excludes" ${PIAZZA} compare --reference t1.csv --compared t2.xyz
    --normal-radius 1 --normal-diameter 2 --cylinder-radius 1 --max-depth 1 --output x.ply)
expect_failure(${WORK_DIR} "LAZ" ${PIAZZA} compare --reference survey.laz --compared t2.xyz
    --normal-radius 2 --cylinder-radius 1 --max-depth 1 --output x.ply)
expect_failure(${WORK_DIR} "E57 is not supported" ${PIAZZA} clean --input scan.e57
    --output x.ply --voxel 1)

run(${WORK_DIR} ${PIAZZA} align --reference surface.xyz --cloud moved.xyz --pairs pairs.txt
    --output aligned.las --matrix matrix.txt)
if(NOT output MATCHES "scale 0.5[0,]" OR NOT output MATCHES " converged")
  message(FATAL_ERROR "align: expected scale 0.5, converged:\n${output}")
endif()
file(READ ${WORK_DIR}/matrix.txt matrix)
if(NOT matrix MATCHES "^0.500000000000 ")
  message(FATAL_ERROR "align: unexpected matrix:\n${matrix}")
endif()
run(${WORK_DIR} ${PIAZZA} align --reference surface.xyz --cloud aligned.las --rigid
    --output aligned_again.ply)
if(NOT output MATCHES "RMS [0-9.e-]+ over 441 pairs")
  message(FATAL_ERROR "align of the aligned LAS:\n${output}")
endif()

run(${WORK_DIR} ${PIAZZA} clean --input surface.xyz --output clean.las --crop -5,-5,-10,5,5,10
    --sor 6,2 --voxel 2)
if(NOT output MATCHES "crop box: +121 of 441" OR NOT output MATCHES "voxel subsampling: +[0-9]+ of 441")
  message(FATAL_ERROR "clean: unexpected counts:\n${output}")
endif()
expect_failure(${WORK_DIR} "K must be a positive integer" ${PIAZZA} clean --input surface.xyz
    --output c2.ply --sor 0,2)
expect_failure(${WORK_DIR} "no point is left" ${PIAZZA} clean --input surface.xyz
    --output c3.ply --crop 100,100,100,200,200,200)

piazza_add_library(piazza_capture SOURCES frame_selector.cc PUBLIC piazza_util opencv_core PRIVATE
                       opencv_imgproc opencv_features2d)

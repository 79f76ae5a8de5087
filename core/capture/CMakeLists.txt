piazza_add_library(piazza_capture SOURCES frame_selector.cc video.cc PUBLIC piazza_util opencv_core
                   PRIVATE opencv_imgproc opencv_features2d)
# OpenCV's video I/O, loaded only by the commands that open a video (core/capture/video.h).
piazza_add_module(video SOURCES video_module.cc LIBS opencv_videoio opencv_core)

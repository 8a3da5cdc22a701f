# TUM RGB-D (Kinect v1, real, 640x480 -> run at 320x240 with --resolution 320x240).
inherit: default.yaml
dataset: tum
render:
  far: 5.0
mapping:
  window: 10  # large real scenes: ten active frames (Sec. IV-A)

# ScanNet (real, 640x480, large rooms with motion blur).
inherit: default.yaml
dataset: scannet
render:
  far: 8.0
mapping:
  window: 10

# ScanNet (real, 640x480, large rooms with motion blur).
inherit: default.yaml
dataset: scannet
render:
  far: 8.0
tracking:
  lr: 0.0005  # the paper's ScanNet value (Sec. IV-A)
mapping:
  window: 10

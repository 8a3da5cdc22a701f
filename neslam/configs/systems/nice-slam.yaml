# The reduced system NICE-SLAM runs: random-pixel tracking on the raw sensor depth (the
# paper's "w/o D_theta" row with NICE-SLAM's tracker). `neslam run --system nice-slam`.
tracking:
  selector: random
prior:
  kind: sensor


inputs: [bags/day*]
steps:
  ingest: {}
  eval-depth: {options: {tiers: [lidar, mono-bbox, 3-tier]}}
  eval-slam:
    options: {variants: [ekf-nn, ekf-jcbb]}
    grid: {range-noise: [0.1, 0.3]}
  calib-check: {}

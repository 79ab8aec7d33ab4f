# fsai SLAM noise model (keys and units: fsai_tools/pipelines/slam/noise.py)
odometry:
  rate_hz: 100.0
  xy_std_min_m: 0.00014003823827327233
  xy_std_per_m: 6.283571546215532e-05
  yaw_std_min_rad: 1.2675824556952329e-05
  yaw_std_per_rad: 0.00037746824133281116
  yaw_std_per_m: 2.253141563606879e-06
  scale_error_std: 0.02
  gyro_bias_std_rad_s: 0.01
  scale_walk_per_sqrt_s: 0.001
  gyro_bias_walk_rad_s_per_sqrt_s: 0.001
  scale_error_abs: 0.0011363737005318786
  gyro_bias_abs_rad_s: 0.000440327678949
  bias_horizon_s: 30.0
measurement:
  range_std_m: 0.15
  bearing_std_deg: 0.2
association:
  ekf_ic_quantile: 0.99
  mrpt_ic_quantile: 0.999999
source:
  fitted_from: /tmp/final-work/v0.1.0-small_track-seed0/dataset
  window_s:
  - 0.0
  - 5.228
  measured_scale_error: 0.001136
  measured_gyro_bias_rad_s: -0.00044
  note: measured values are reported here only; filters get the allowances
  measurement: eval-slam --range-noise/--bearing-noise

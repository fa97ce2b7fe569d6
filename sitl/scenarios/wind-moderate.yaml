# The paper's outdoor flights: "moderate winds". About 2 m/s mean from the south-west with gusts,
# AR.Drone-like navdata odometry (noise, 1 % scale error) and a sonar good to 6 m.
scenario_version: 1
name: wind-moderate
seed: 2013
wind:
  mean_ned_m_s: [1.41, 1.41, 0.0]
  gust_std_m_s: 0.5
  gust_tau_s: 3.0
imu:
  # the reported attitude's errors as ArduCopter's EKF3 made them against its SITL truth
  # (tests/data/ardupilot-copter-sitl; docs/sitl.md): 0.07 deg, slow (about 10 s) and smooth, no white part.
  # Not PX4 SIH's 0.85 deg (scenario px4-sih): a tilt error reads as wind (g x 0.015 rad against the drag's
  # 0.15-0.27 /s is 0.5-1 m/s), which no estimator can tell apart, and these scenarios measure the wind estimate
  attitude_error_deg: 0.07
  attitude_error_tau_s: 10.0
  gyro_noise_deg_s: 0.5
rangefinder:
  max_range_m: 6.0
  noise_m: 0.03
odometry:
  noise_m_s: 0.05
  bias_frd_m_s: [0.0, 0.0]
  scale_error_pct: 1.0

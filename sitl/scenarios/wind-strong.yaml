# Strong wind: 6 m/s mean from the south-west with 0.5 m/s gusts (issue 13: drift and the speed limit in strong
# wind), otherwise as wind-moderate (AR.Drone-like navdata odometry, a sonar good to 6 m).
scenario_version: 1
name: wind-strong
seed: 2013
wind:
  mean_ned_m_s: [4.24, 4.24, 0.0]
  gust_std_m_s: 0.5
  gust_tau_s: 3.0
imu:
  attitude_noise_deg: 0.2
  gyro_noise_deg_s: 0.5
rangefinder:
  max_range_m: 6.0
  noise_m: 0.03
odometry:
  noise_m_s: 0.05
  bias_frd_m_s: [0.0, 0.0]
  scale_error_pct: 1.0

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
  attitude_noise_deg: 0.2
  gyro_noise_deg_s: 0.5
rangefinder:
  max_range_m: 6.0
  noise_m: 0.03
odometry:
  noise_m_s: 0.05
  bias_frd_m_s: [0.0, 0.0]
  scale_error_pct: 1.0

# PX4's own estimate as recorded against its SIH simulator (tests/data/px4-sih-sitl): its ODOMETRY velocity
# was 0.20-0.24 m/s (std per axis) off the truth, correlated over ~2.5 s, while its GPS-aided position
# stayed within 0.11-0.15 m. Flying on its velocity alone drifts; its position estimate does not. Its
# reported attitude was 0.85 deg (std per axis) off the truth, correlated over 3-6 s, smooth: successive
# samples followed its own rates to within 0.01-0.02 deg of white noise.
scenario_version: 1
name: px4-sih
seed: 6
odometry:
  noise_m_s: 0.01
  drift_std_m_s: 0.22
  drift_tau_s: 2.5
imu:
  attitude_noise_deg: 0.02
  attitude_error_deg: 0.85
  attitude_error_tau_s: 5.0
autopilot:
  position: gps
  position_noise_m: 0.13

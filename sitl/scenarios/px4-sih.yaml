# PX4's own estimate as recorded against its SIH simulator (tests/data/px4-sih-sitl): its ODOMETRY velocity
# was 0.20-0.24 m/s (std per axis) off the truth, correlated over ~2.5 s, while its GPS-aided position
# stayed within 0.11-0.15 m. Flying on its velocity alone drifts; its position estimate does not.
scenario_version: 1
name: px4-sih
seed: 6
odometry:
  noise_m_s: 0.01
  drift_std_m_s: 0.22
  drift_tau_s: 2.5
autopilot:
  position: gps
  position_noise_m: 0.13

# Parrot AR.Drone 1 as configured in the paper's own code
# (MultirotorController4mavwork: config_controller_Parrot.h, EKF_config_Parrot.h; original-code-notes 5.1, 3.4).
# Normalised commands converted to SI: 1 tilt unit = 24 deg (RAD2TILTREF), 1 yaw unit = 100 deg/s, 1 gaz unit = 1 m/s.
profile_version: 1
name: ardrone1
description: Parrot AR.Drone 1, MAVwork-era configuration of the original controller (Feb 2013)
driver_uri: ardrone:192.168.1.1
envelope:
  v_xy_max_m_s: 2.0
  v_at_max_m_s: 1.5         # 0.75 x VXY_MAX
  v_ct_max_m_s: 0.5
  v_z_max_m_s: 1.0
  v_at_z_max_m_s: 0.75
  v_ct_z_max_m_s: 0.25
  r_conf_m: 0.25            # TRAJPLAN_CHECKPOINT_RADIUS
  v_stall_turn_m_s: 0.25
  t_rv_max_s: 1.7           # SPEEDPLAN_SPEED_TR
  a_xy_max_m_s2: 0.5
planner:
  checkpoint_clearance_m: 0.7
  turn_alpha_min_deg: 75
  turn_alpha_max_deg: 171
  lookahead_waypoints: 5
  tilt_feedforward: false   # SM_TRAJECTORYMODE_ACTIVATE_TILTFO commented out
  tilt_feedforward_tr_s: 0.30
control:
  rate_hz: 33.333           # Ts = 0.030 s
  max_tilt_deg: 24
  yaw_rate_max_deg_s: 50    # DYAWMAX 0.5 x 100 deg/s
  position_xy: {kp: 0.51, ki: 0.0, kd: 0.8262}
  position_z: {kp: 0.66695, ki: 0.0, kd: 0.1734}
  velocity_xy: {kp: 0.1348, ki: 0.1348, kd: 0.0293}  # 0.3218, 0.3218, 0.0699 x 24 deg
  yaw: {kp: 0.977, ki: 0.0, kd: 0.117}               # 0.56, 0.0672 x 100 deg/s
  # Identified friction curve (Parrot_Model_Parameters.m): vx = 2.625 sin(0.2703/deg pitch),
  # vy = 2.172 sin(0.2961/deg roll). Off in every original config; enable with:
  # friction_linearisation: {v_sat_x_m_s: 2.625, k_x_per_rad: 15.487, v_sat_y_m_s: 2.172, k_y_per_rad: 16.965}
  friction_linearisation: null
  output_tilt_filter_tr_s: 0.30
  thrust: null
estimation:
  tilt_accel_gain: 2.0      # ktr
  attitude_reversion_tau_s: 0.0406  # pitch pole of EKF_model_Parrot (X1' = -24.607 X1, inputs never set)
  drag_linear_per_s: 0.97216   # ktr * ki * ci = 2.0 * 0.12152 * 4.0
  drag_quadratic_per_m: 0.24304  # ktr * ki
  body_velocity_std_m_s: 0.0667  # 0.2/3
  altitude_std_m: 0.0667
  yaw_std_deg: 6.67         # 20/3
  attitude_std_deg: 0.333   # 1/3
  max_body_speed_m_s: 2.0   # EKF_MAXIMUM_ADMISIBLE_SPEED
  altitude_min_m: 0.0
  altitude_max_m: 6.0

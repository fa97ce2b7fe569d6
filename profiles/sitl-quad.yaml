# A generic small quadrotor flown in the built-in SITL over MAVLink (PX4-style SET_ATTITUDE_TARGET with thrust).
# Envelope as the paper's AR.Drone 2.0 experiments, so SITL results compare with Table 1.
profile_version: 1
name: sitl-quad
description: Built-in point-mass SITL quadrotor, MAVLink attitude + thrust
driver_uri: mavlink:udpin:127.0.0.1:14540
envelope:
  v_xy_max_m_s: 2.75
  v_at_max_m_s: 2.0
  v_ct_max_m_s: 0.75
  v_z_max_m_s: 1.0
  v_at_z_max_m_s: 0.75
  v_ct_z_max_m_s: 0.25
  r_conf_m: 0.25
  v_stall_turn_m_s: 0.25
  t_rv_max_s: 1.20
  a_xy_max_m_s2: 0.70
planner:
  checkpoint_clearance_m: 0.35
  tilt_feedforward: true
control:
  rate_hz: 50
  max_tilt_deg: 20
  yaw_rate_max_deg_s: 50
  position_xy: {kp: 0.8, ki: 0.0, kd: 0.2}
  position_z: {kp: 1.0, ki: 0.0, kd: 0.1}
  velocity_xy: {kp: 0.12, ki: 0.04, kd: 0.0}
  yaw: {kp: 1.0, ki: 0.0, kd: 0.1}
  friction_linearisation: null
  output_tilt_filter_tr_s: 0.25     # as the original's output LPF: keeps odometry noise out of the attitude
  thrust:
    hover_thrust_norm: 0.5
    kp_per_m_s: 0.15
    ki_per_m: 0.05
    thrust_min_norm: 0.1
    thrust_max_norm: 0.9
estimation:
  tilt_accel_gain: 1.0
  drag_linear_per_s: 0.3
  drag_quadratic_per_m: 0.05
  max_body_speed_m_s: 4.0
  altitude_min_m: -1.0
  altitude_max_m: 12.0
sim:
  autopilot: px4            # SET_ATTITUDE_TARGET thrust = normalised collective thrust
  mass_kg: 1.0
  hover_thrust_norm: 0.5    # matches control.thrust.hover_thrust_norm
  attitude_tau_s: 0.08
  drag_linear_per_s: 0.3    # matches estimation.drag_*
  drag_quadratic_per_m: 0.05
  max_tilt_deg: 35

# AscTec Pelican with a down-facing camera, as configured in the paper's own code
# (config_controller_Pelican.h, EKF_model_Pelican.cpp, MAVwork Pelican proxy; original-code-notes 5.2, 4.3).
# 1 tilt unit = 12 deg (RAD2TILTREF), 1 yaw unit = 100 deg/s, 1 gaz unit = 0.5 m/s.
profile_version: 1
name: pelican
description: AscTec Pelican, indoor optical-flow configuration (VXY_MAX 0.5 m/s)
driver_uri: pelican:/dev/ttyUSB0:57600   # HL serial 0, the stock AutoPilot protocol (docs/protocols.md B.1)
envelope:
  v_xy_max_m_s: 0.5
  v_at_max_m_s: 0.375
  v_ct_max_m_s: 0.125
  v_z_max_m_s: 0.5
  v_at_z_max_m_s: 0.375
  v_ct_z_max_m_s: 0.125
  r_conf_m: 0.25
  v_stall_turn_m_s: 0.25
  t_rv_max_s: 1.7
  a_xy_max_m_s2: 0.5
planner:
  checkpoint_clearance_m: 0.7
  tilt_feedforward: false
control:
  rate_hz: 16.667           # Ts = 0.060 s
  max_tilt_deg: 9           # proxy: max allowed euler 9 deg
  yaw_rate_max_deg_s: 40    # DYAWMAX 0.4 x 100 deg/s
  position_xy: {kp: 0.8419, ki: 0.0, kd: 0.8419}
  position_z: {kp: 0.3335, ki: 0.0, kd: 0.0867}     # 0.66695, 0.1734 x 0.5 m/s
  velocity_xy: {kp: 0.1498, ki: 0.02996, kd: 0.0}   # vx: 0.71521, 0.14304 x 12 deg (vy: 0.73059, 0.36530)
  yaw: {kp: 0.977, ki: 0.0, kd: 0.117}
  friction_linearisation: null
  output_tilt_filter_tr_s: 0.30
  thrust:                   # proxy vertical-speed PI (AltSpeedController)
    hover_thrust_norm: 0.6
    kp_per_m_s: 0.1
    ki_per_m: 0.04
    thrust_min_norm: 0.45
    thrust_max_norm: 0.9
estimation:
  odometry_source: flow     # the Pelican measures no velocity of its own (IMU_CALCDATA's speed_x/y are integrated
                            # accelerations, unusable): the camera's flow, as the MAVwork proxy's optical flow
  tilt_accel_gain: 1.317
  drag_linear_per_s: 0.45   # ktr * ki * ci = 1.317 * 0.1139 * 3.0
  drag_quadratic_per_m: 0.15  # ktr * ki
  body_velocity_std_m_s: 0.0667
  altitude_std_m: 0.0667
  yaw_std_deg: 6.67
  attitude_std_deg: 0.333
  max_body_speed_m_s: 0.75  # paper: about 0.5-0.75 m/s measurable indoors
  altitude_min_m: -0.5       # the AutoPilot's fused height relative to the ground reads a little below it
  altitude_max_m: 8.0       # the proxy forced a descent above 4.5 m, its ultrasound's range (original-code-notes
                            # 4.3); here the height is the AutoPilot's pressure-fused one, with no such range
sim:                        # the Pelican as the built-in simulated AutoPilot flies it (sitl/pelican.py; not identified)
  mass_kg: 1.65             # Pelican with a 6 Ah 3S battery and a camera
  hover_thrust_norm: 0.6    # matches control.thrust.hover_thrust_norm (the proxy's feed-forward)
  attitude_tau_s: 0.1       # the LL attitude loop
  yaw_rate_tau_s: 0.15
  thrust_tau_s: 0.05
  max_tilt_deg: 51          # +-2047 stick counts = +-51.2 deg (K_stick 25 mdeg a count)
  drag_linear_per_s: 0.342  # with the quadratic term, the same steady speed per tilt as estimation's model
  drag_quadratic_per_m: 0.114   # (estimation.drag_* / tilt_accel_gain)
  battery_capacity_wh: 66.6 # 6000 mAh 3S
  hover_power_w: 260        # ~15 min of hover

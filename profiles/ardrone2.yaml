# Parrot AR.Drone 2.0 with the configuration of the paper's experiments (Pestana et al. 2013, section 5).
# Envelope: the paper's values. Gains: the ROS-era AR.Drone 2.0 configuration
# (cvg_quadrotor_swarm trajectory_controller_config.xml, JINT13 comments; original-code-notes section 5.4),
# with normalised commands converted to SI: 1 tilt command unit = 12 deg (ardrone_autonomy euler_angle_max),
# 1 yaw command unit = 100 deg/s, 1 altitude command unit = 1 m/s.
profile_version: 1
name: ardrone2
description: Parrot AR.Drone 2.0, paper section 5 envelope (v_xy_max 2.75 = 2.0 along-track + 0.75 cross-track)
driver_uri: ardrone:192.168.1.1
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
  turn_alpha_min_deg: 75
  turn_alpha_max_deg: 171
  lookahead_waypoints: 5
  tilt_feedforward: true
  tilt_feedforward_tr_s: 0.30
  braking_margin: none      # the speed reference follows decelerations at once (control.speed_reference_tr_s)
  acceleration_lead: reference   # ...and lags accelerations by 0.9 / 3 s: the plan taken that far ahead (docs/navigation.md)
control:
  rate_hz: 30
  max_tilt_deg: 15          # 0.70 (pitch_max, STACKV_09) of the firmware's ~21 deg limit
  yaw_rate_max_deg_s: 50    # paper: yaw speed saturated at 50 deg/s
  position_xy: {kp: 0.51, ki: 0.0, kd: 0.2475}     # DeltaKp 0.25 x (Kp 2.04, Kd 0.99)
  position_z: {kp: 0.665, ki: 0.0, kd: 0.175}      # DeltaKp 0.5 x (Kp 1.33, Kd 0.35), NED sign
  # The speed loop: kp and ki 3x the original's (DeltaKp 0.045 x (7.1521, 7.1521, 1.5534) x 12 deg = 0.0674, 0.0674,
  # 0.0146). At 0.4 deg of tilt per 0.1 m/s the original's let 0.5 m/s gusts carry the vehicle 5-21 % past v_at_max
  # for seconds; at 3x: within 5 %, d_mean halved on Table 1, phase margin 48 deg (50 before), gain margin 16 dB (24),
  # on a linear model of this profile's sim section (docs/results.md, issue 13). kd as the original. On a real
  # AR.Drone whose attitude lags more than the paper's 200-300 ms, go back towards 0.0674.
  velocity_xy: {kp: 0.2022, ki: 0.2022, kd: 0.0146}
  yaw: {kp: 0.838, ki: 0.0, kd: 0.351}             # DeltaKp 0.30 x (Kp 1.60, Kd 0.67) x 100 deg/s
  friction_linearisation: null
  output_tilt_filter_tr_s: 0.30    # the original's pitch/roll output LPF (Controller_Multirotor, tr 0.30 s)
  speed_reference_tr_s: 0.90       # ~0.3 s lag of attitude + output filter: keeps v_at_max (docs/results.md, issue 13)
  thrust: null              # the AR.Drone takes climb-rate commands
estimation:
  # No AR.Drone 2.0 model constants were published (the AR.Drone 1 identification, EKF_model_Parrot, is in
  # the ardrone1 profile: gain 2.0, drag 0.97216 / 0.24304). These match the simulated AR.Drone 2.0 below;
  # identify them on your vehicle (docs/profiles.md).
  tilt_accel_gain: 1.0
  drag_linear_per_s: 0.15
  drag_quadratic_per_m: 0.03
  body_velocity_std_m_s: 0.0667
  altitude_std_m: 0.0667
  yaw_std_deg: 6.67
  attitude_std_deg: 0.333
  max_body_speed_m_s: 3.0   # paper: the AR.Drone 2 measures speed reliably up to about 3 m/s
  altitude_min_m: 0.0
  altitude_max_m: 9.0       # paper: reliable below 9 m outdoors
sim:                        # the AR.Drone 2.0 as the built-in SITL flies it (not identified values)
  autopilot: ardupilot      # climb-rate commands, as the AR.Drone takes them (thrust 0.5 = hold)
  mass_kg: 0.42             # outdoor hull
  hover_thrust_norm: 0.5
  attitude_tau_s: 0.12      # ~0.26 s 10-90 % rise time (paper: 200-300 ms)
  yaw_rate_tau_s: 0.1
  climb_tau_s: 0.3
  max_tilt_deg: 21          # firmware euler_angle_max
  drag_linear_per_s: 0.15   # ~7 m/s at 15 deg of tilt in still air
  drag_quadratic_per_m: 0.03
  autopilot_params:         # the AR.Drone's vertical speed command range (cm/s) and a 1 s command watchdog
    - {name: WPNAV_SPEED_UP, value: 100}
    - {name: WPNAV_SPEED_DN, value: 100}
    - {name: GUID_TIMEOUT, value: 1.0}
  battery_capacity_wh: 11.1 # 1000 mAh 3S
  hover_power_w: 55         # ~12 min of hover

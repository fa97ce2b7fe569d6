# The fault-injection matrix (issue 12): one row per scenario, flown in the SITL against ground truth by
# benchmarks/faults.py (every row) and tests/integration/test_faults.py (the rows marked test: true).
#
# Each row: the fault (sitl/scenario.py Fault: kind, start_s, duration_s, value) on the calm scenario (or the
# shipped scenario named by `scenario`), or a stop of the companion process (SIGSTOP at about at_s of simulated time for wall_s of wall time: flown paced
# at 3x, as in lockstep a stopped companion stops simulated time too), the odometry and mission it is flown
# with, or a ground station on demo's --gcs link (`ground`, flown paced at 3x too: its heartbeat from the
# start, and from at_s `do`: change_speed, the same MAV_CMD_DO_CHANGE_SPEED at rate_hz of simulated time for
# duration_s; silence, nothing more, the link cut; targets, each SET_POSITION_TARGET_LOCAL_NED position three
# times), or a kill (`kill`: SIGKILL at about at_s, then `companion run` started again on the same link, and the
# vehicle watched for held_s more; paced at 3x), `demo_args` for the flight, and what must happen:
#   expect: completed  - the mission is completed and the vehicle lands
#   expect: land       - the companion ends the flight and lands within within_s of the fault's start, saying
#                        `says` (a part of the outcome message); when the Pelican's serial switch goes off (the
#                        pilot lands), within_s bounds the last command its AutoPilot received after the switch
#   expect: refused    - the companion refuses to take off, saying `says`; the vehicle never leaves the ground
#   expect: returned   - the companion flies back to the take-off point and lands within 1.5 m of it, saying `says`
#   expect: handed_over - the autopilot keeps the vehicle (armed in its own mode, or landed), saying `says`: the
#                        policy's `hold` (within within_s of the fault, if given), or (kill) the companion killed, its
#                        autopilot's failsafe holding, and a companion started again beside it refusing to take over
#   expect: cut        - the vehicle's motors are cut (the AR.Drone's own emergency): nothing is commanded after
#                        within_s of the fault, saying `says`; it falls (no descent limit), and ends landed and disarmed
# `profile_set`: profile keys set for the row (e.g. integrity.on_estimate_untrusted: hold), on `profile`'s file.
# `logs`: a line of events.log must say this. A row may also bound how the route was flown (ground truth): max_d_max_m, the largest distance from the path;
# max_vertical_m_s, the fastest vertical speed in trajectory mode.
# Every row also passes only if the mission and the parameters the companion holds at the end are those it
# started with (outcome.json `held`), and, against ground truth: the vehicle ends landed and disarmed, never leaves the
# geofence (50 m, 10 m up for sitl-quad) and never descends faster than max_descent_m_s (1.5 m/s: twice
# PX4's 0.7 m/s MPC_LAND_SPEED, a hard landing but not a fall). The route starts at about 10 s of simulated
# time; the faults start at 20 s, on the first leg of the square at speed.
rows:
  - name: odometry glitch 2 m/s for 3 s
    odometry: vehicle
    faults: [{kind: odometry_glitch, start_s: 20, duration_s: 3, value: 2.0}]
    expect: land
    within_s: 1.0
    says: "then fused: the estimate jumped"
    test: true
  - name: odometry glitch, handed over to the autopilot's hold
    odometry: vehicle
    faults: [{kind: odometry_glitch, start_s: 20, duration_s: 3, value: 2.0}]
    profile_set: {integrity.on_estimate_untrusted: hold}   # for an autopilot with its own position source
    expect: handed_over     # PX4 AUTO.LOITER: it holds on its own estimate; the companion commands no more
    within_s: 1.0
    says: "handed over to the autopilot: estimate untrusted"
    test: true
  - name: odometry dropout 2 s
    odometry: vehicle
    faults: [{kind: odometry_dropout, start_s: 20, duration_s: 2}]
    expect: land
    within_s: 1.5
    says: "flying blind: no horizontal velocity"
  - name: odometry dropout 10 s
    odometry: vehicle
    faults: [{kind: odometry_dropout, start_s: 20, duration_s: 10}]
    expect: land
    within_s: 1.5
    says: "flying blind: no horizontal velocity"
  - name: rangefinder dropout 2 s
    odometry: vehicle
    faults: [{kind: rangefinder_dropout, start_s: 20, duration_s: 2}]
    expect: completed            # the height comes from the autopilot's local z meanwhile
  - name: rangefinder dropout 10 s
    odometry: vehicle
    faults: [{kind: rangefinder_dropout, start_s: 20, duration_s: 10}]
    expect: completed
  - name: rangefinder stuck
    odometry: vehicle
    faults: [{kind: rangefinder_stuck, start_s: 20}]
    expect: land            # the same reading to the centimetre while PX4's local z moves: stuck
    within_s: 1.0
    says: "stuck"
    test: true
  - name: attitude NaN for 2 s
    odometry: vehicle
    faults: [{kind: attitude_nan, start_s: 20, duration_s: 2}]
    expect: land
    within_s: 1.5
    says: "flying blind: no attitude"
    test: true
  - name: wind gust to 6 m/s for 5 s
    odometry: vehicle
    faults: [{kind: wind_gust, start_s: 20, duration_s: 5, value: 6.0}]
    expect: completed
  - name: autopilot link cut 1 s
    odometry: vehicle
    faults: [{kind: link_cut, start_s: 20, duration_s: 1}]
    expect: land
    within_s: 1.5
    says: "telemetry lost"
  - name: autopilot link cut 10 s
    odometry: vehicle
    faults: [{kind: link_cut, start_s: 20, duration_s: 10}]
    expect: land            # the land is lost on the cut link: asked again until the autopilot answers
    within_s: 1.5
    says: "telemetry lost"
    test: true
  - name: AR.Drone Wi-Fi cut 1 s      # the AR.Drone protocol (demo --vehicle ardrone2): navdata and AT both lost
    vehicle: ardrone2
    profile: ardrone2
    odometry: vehicle
    faults: [{kind: link_cut, start_s: 20, duration_s: 1}]
    expect: land            # link loss after 0.5 s without navdata; the land goes out when the Wi-Fi returns
    within_s: 1.5
    says: "telemetry lost"
    test: true
  - name: AR.Drone Wi-Fi cut 5 s
    vehicle: ardrone2
    profile: ardrone2
    odometry: vehicle
    faults: [{kind: link_cut, start_s: 20, duration_s: 5}]
    expect: land            # after 2 s the drone's own watchdog hovers it (COM_LOST); then the land arrives
    within_s: 1.5
    says: "telemetry lost"
  - name: AR.Drone navdata in demo mode only   # the drone acknowledges general:navdata_demo FALSE, keeps demo mode
    vehicle: ardrone2
    profile: ardrone2
    odometry: vehicle
    faults: [{kind: navdata_demo_only, start_s: 0}]
    expect: refused         # it did not take its configuration: the PCMD limits cannot be trusted either
    says: "demo mode only"
    test: true
  - name: AR.Drone emergency (motors cut in flight)   # the drone's own cut-out (a collision, a blocked propeller)
    vehicle: ardrone2
    profile: ardrone2
    odometry: vehicle
    faults: [{kind: emergency, start_s: 20}]
    expect: cut             # the driver sees the state bit in the next navdata packet: nothing more is commanded
    within_s: 0.1
    says: "emergency state"
    test: true
  - name: Pelican serial switch off (the pilot takes over)   # the R/C channel-5 switch flipped off mid-route
    vehicle: pelican
    profile: pelican
    odometry: flow
    faults: [{kind: pilot_takeover, start_s: 20}]
    expect: land            # the companion stops commanding at once (the simulated AutoPilot counts what comes
    within_s: 0.035         # after): one poll period (RC_DATA polled first, every 30 ms) and the lockstep's 5 ms tick;
                            # the landing is the pilot's (he holds 5 s, then lands)
    says: "the pilot took over"
    test: true
  - name: Pelican cable pulled 0.8 s and plugged back   # the pty closed, a new one in its place
    vehicle: pelican
    profile: pelican
    odometry: flow
    faults: [{kind: serial_unplugged, start_s: 20, duration_s: 0.8}]
    expect: land            # link loss after 0.5 s without an answer; the landing goes out on the new line
    within_s: 1.0
    says: "telemetry lost"
    test: true
  - name: Pelican line noise, 12 bytes before every frame for 10 s   # a noisy cable: the frames behind are kept
    vehicle: pelican
    profile: pelican
    odometry: flow
    faults: [{kind: serial_garbage, start_s: 20, duration_s: 10, value: 12}]
    expect: completed
    logs: "serial line:"
  - name: camera dropout 2 s
    odometry: flow
    faults: [{kind: camera_dropout, start_s: 20, duration_s: 2}]
    expect: completed            # the envelope holds the vehicle (no flow: speed 0) until frames come back
  - name: camera dropout 10 s   # with the wind in the EKF (issue 13) the velocity's uncertainty grows with the
    odometry: flow               # wind's once nothing measures the velocity: about 5 s after the last frame it
    faults: [{kind: camera_dropout, start_s: 20, duration_s: 10}]   # passes integrity.max_velocity_std_m_s (1 m/s),
    expect: land                 # before flow.lost_land_after_s (15 s); before the wind states the vehicle held
    within_s: 6.0                # the 10 s on its prediction and completed
    says: "velocity uncertainty"
  - name: camera dropout 20 s
    odometry: flow
    faults: [{kind: camera_dropout, start_s: 20, duration_s: 20}]
    expect: land
    within_s: 6.0                # the velocity's uncertainty, as above (flow.lost_land_after_s, 15 s, came first before)
    says: "velocity uncertainty"
  - name: camera frozen 5 s       # the same frame again and again: the flow node rejects each as identical to the
    odometry: flow               # one before (no flow, as a dropout), where it once fused their exact zero and
    faults: [{kind: camera_frozen, start_s: 20, duration_s: 5}]   # relied on the EKF's gate to refuse it (which a
    expect: land                 # slow or hovering vehicle passes); the velocity's uncertainty lands it, as above
    within_s: 6.0
    says: "velocity uncertainty"
    logs: "camera frozen"
    test: true
  - name: companion stopped 1 s (SIGSTOP)
    odometry: vehicle
    stop: {at_s: 20, wall_s: 1}   # paced at 3x: 3 s of flight without the companion; PX4 holds position after 1.1 s
    expect: land                  # timed from the stop (the last cycle before the pause), not from at_s
    within_s: 4.0
    says: "starved of CPU"
  - name: companion stopped 5 s (SIGSTOP)
    odometry: vehicle
    stop: {at_s: 20, wall_s: 5}
    expect: land
    within_s: 16.0
    says: "starved of CPU"
  - name: attitude out of range (roll 4 rad) for 2 s
    odometry: vehicle
    faults: [{kind: attitude_out_of_range, start_s: 20, duration_s: 2, value: 4.0}]
    expect: land            # beyond ATTITUDE's -pi..pi: no sample, as for NaN
    within_s: 1.5
    says: "flying blind: no attitude"
  - name: malformed MAVLink at 1000 packets/s for 20 s
    odometry: vehicle
    faults: [{kind: mavlink_flood, start_s: 20, duration_s: 20, value: 1000}]
    expect: completed       # noise, bad CRCs, truncated frames, unknown ids and flags: counted, never a message
    test: true
  - name: battery critical (5 %)
    odometry: vehicle
    faults: [{kind: battery_drop, start_s: 20, value: 5}]
    expect: land
    within_s: 1.0
    says: "battery critical"
    test: true
  - name: battery low (12 %)
    odometry: vehicle
    faults: [{kind: battery_drop, start_s: 20, value: 12}]
    expect: returned        # below integrity.battery_return_pct (15 %): home at its height, and land there
    says: "battery low: 12 % left"
    test: true
  - name: camera unreadable frames for 2 s
    odometry: flow
    faults: [{kind: camera_unreadable, start_s: 20, duration_s: 2}]
    expect: completed       # each rejected, the stream read on; the envelope holds the vehicle meanwhile
  - name: camera frame size change for 2 s
    odometry: flow
    faults: [{kind: camera_resized, start_s: 20, duration_s: 2}]
    expect: completed       # half size, the same aspect ratio: intrinsics scaled, tracks restarted at each change
  - name: camera unreadable frames, then frames of half size
    odometry: flow
    faults: [{kind: camera_unreadable, start_s: 20, duration_s: 0.5}, {kind: camera_resized, start_s: 24, duration_s: 2}]
    expect: completed       # issue 14: each unreadable frame rejected; the half-size ones measured, intrinsics scaled
    logs: "intrinsics scaled by 0.5"
    test: true
  - name: textureless floor for 20 s
    odometry: flow
    faults: [{kind: textureless, start_s: 20, duration_s: 20}]
    expect: land
    # poor flow is not fused: on the EKF's prediction alone its velocity uncertainty passes
    # integrity.max_velocity_std_m_s (1 m/s) within about 5 s; flow.lost_land_after_s (15 s) stands behind it
    within_s: 16.0
    says: "velocity uncertainty"
  - name: altitude source missing at take-off
    odometry: vehicle
    scenario: no-altitude
    expect: refused
    says: "no altitude"
    test: true
  - name: velocity source missing at take-off
    odometry: vehicle
    faults: [{kind: odometry_dropout, start_s: 0}]
    expect: refused
    says: "no horizontal velocity"
  - name: DO_CHANGE_SPEED repeated at 20 Hz for 20 s
    odometry: vehicle
    ground: {do: change_speed, at_s: 20, duration_s: 20, rate_hz: 20, speed_m_s: 1.0}   # the same cap, from 20 s
    expect: completed       # the cap applies once (one re-plan); the repeats change nothing
    max_d_max_m: 0.5        # the nominal square's d_max is 0.2-0.3 m (ground truth, one lap)
    max_vertical_m_s: 0.9   # v_at_z_max 0.75 m/s; re-planning on each once reached 1.86 m/s against a 1.0 limit
  - name: companion starved of CPU for 5 s
    odometry: vehicle
    starve: {at_s: 20, wall_s: 5, hogs: 15}  # pinned to one core with 15 busy processes: 1/16 of a core
    expect: land            # every input handled late (its cycles run on time after them): the loop check lands
    within_s: 4.0
    says: "starved of CPU"
  - name: ground station link cut
    odometry: vehicle
    ground: {do: silence, at_s: 20}
    demo_args: [--then, hover, --gcs-timeout, "10"]   # hover after the route, waiting for commands
    expect: completed       # the route needs no ground station; hovering idle with none heard for 10 s: land
    logs: "no ground station heard for 10 s while holding: landing"
  - name: a pilot takes over (R/C mode switch to Position)
    odometry: vehicle
    faults: [{kind: pilot_takeover, start_s: 20}]
    expect: land            # the default on_left_offboard: the autopilot is asked to land
    within_s: 1.5           # the mode change shows in the next HEARTBEAT (1 Hz)
    says: "the vehicle left offboard control"
  - name: a pilot takes over, and keeps it (on_left_offboard hold)
    odometry: vehicle
    faults: [{kind: pilot_takeover, start_s: 20}]
    profile_set: {integrity.on_left_offboard: hold}
    expect: handed_over     # the companion leaves the vehicle in the pilot's Position mode and commands nothing
    within_s: 1.5
    says: "handed over to the autopilot: the vehicle left offboard control"
  - name: ground station link cut, returning home
    odometry: vehicle
    ground: {do: silence, at_s: 20}
    demo_args: [--then, hover, --gcs-timeout, "10"]
    profile_set: {integrity.on_gcs_silent: return}
    expect: completed       # the route, then hovering idle with none heard for 10 s: back home, landed there
    logs: "no ground station heard for 10 s while holding: returning to the take-off point"
  - name: position targets below the ground and outside the fence
    odometry: vehicle
    ground: {do: targets, at_s: 20, targets: [[0.0, 0.0, 5.0], [80.0, 0.0, -3.0]]}   # 5 m down; 80 m north
    expect: completed       # both refused before they fly; the mission goes on
    logs: "position target from 255/190 rejected"
  - name: companion killed (SIGKILL) and restarted
    odometry: vehicle
    kill: {at_s: 20, held_s: 10}   # paced at 3x; the restart is `companion run` on the same link
    expect: handed_over     # PX4 falls back to Position mode (COM_OBL_RC_ACT 0) and holds; the restart never takes it
    says: "refusing to take off: the autopilot says the vehicle is in the air"

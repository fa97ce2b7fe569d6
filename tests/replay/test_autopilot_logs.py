"""Replays of the recorded ArduCopter and PX4 sessions (tests/data/ardupilot-copter-sitl, tests/data/px4-sih-sitl)
through the MAVLink driver's telemetry decoder and the companion's estimator, against the simulators' truth.

No network: the autopilot's messages are fed in their recorded order with their recorded times. The
figures the tolerances come from are in each folder's README and in docs/results.md.
"""

import itertools
import logging
import math

import numpy as np
import pytest

from companion.messages import Quantity
from companion.replay.autopilot_log import read_tlog, replay_autopilot_log
from drivers.mavlink.conventions import mavlink
from drivers.mavlink.telemetry import Telemetry
from profiles import load_profile
from tests.datafiles import data_file

pytestmark = pytest.mark.slow
AP_GPS = "ardupilot-copter-sitl/arducopter-gps.tlog"
AP_FLOW = "ardupilot-copter-sitl/arducopter-nogps-flow.tlog"
PX4 = "px4-sih-sitl/px4-sih.tlog"


@pytest.fixture(scope="module")
def replays():
    profile = load_profile("sitl-quad")
    cache = {}

    def get(name, odometry="vehicle", without=frozenset()):
        key = (name, odometry, without)
        if key not in cache:
            cache[key] = replay_autopilot_log(data_file(name), profile, odometry, without)
        return cache[key]
    return get


def rms(values) -> float:
    return float(np.sqrt(np.mean(np.square(values))))


# ---- ArduCopter ----------------------------------------------------------------------------------

def test_arducopter_gps_height_from_the_relative_barometer_velocity_from_local_position_ned(replays):
    # The recording armed at 23 s, before ArduPilot had a position (41.6 s): LOCAL_POSITION_NED first came in
    # flight, with no ground reference for its z, x and y, so the height came from the barometer, relative to
    # the ground reference it had after its 0 -> 584 m jump, and there was no position to fuse.
    r = replays(AP_GPS)
    assert r.sources == {Quantity.ATTITUDE: "ATTITUDE", Quantity.ALTITUDE: "HIGHRES_IMU",
                         Quantity.VELOCITY: "LOCAL_POSITION_NED"}
    # ArduPilot's own vertical error in this log: rms 0.016 m, max 0.069 m (README); the estimate adds filter lag
    assert rms(r.height_errors_m) < 0.05 and np.max(np.abs(r.height_errors_m)) < 0.2
    # its velocity (GPS-aided, within 0.01-0.02 m/s per axis of the truth): the estimate stays within 0.1 m/s
    assert rms(r.velocity_errors_m_s) < 0.05 and np.max(r.velocity_errors_m_s) < 0.1


def test_arducopter_amsl_barometer_never_reads_as_a_height(replays):
    # pressure_alt is 0 until the EKF origin (20 s), then 584.09 m on the ground: the companion's heights are
    # differences from the ground reference, so nothing near 584 m (or 62 m) is ever published.
    telemetry, heights, raw, t0 = Telemetry(), [], [], None
    for stamp, msg in read_tlog(data_file(AP_GPS)):
        t0 = t0 or stamp
        if msg.get_srcComponent() != 1:
            continue
        if msg.get_type() == "HIGHRES_IMU":
            raw.append(msg.pressure_alt)
        for sample in telemetry.handle(msg, stamp - t0):
            if getattr(sample, "source", "") == "baro":
                heights.append((stamp - t0, sample.altitude_m))
    assert max(raw) > 580.0 and min(raw) == 0.0               # the recording really has the jump
    on_ground = [h for t, h in heights if t < 41.0]            # before the take-off (LOCAL_POSITION_NED from 41.6 s)
    assert len(on_ground) > 500 and max(abs(h) for h in on_ground) < 0.5
    r = replays(AP_GPS)
    assert max(r.estimate_height_m) < max(r.truth_height_m) + 0.2


def test_arducopter_without_gps_height_from_the_rangefinder_velocity_from_its_flow_ekf(replays):
    r = replays(AP_FLOW)
    assert r.sources[Quantity.ALTITUDE] == "DISTANCE_SENSOR" and r.sources[Quantity.VELOCITY] == "LOCAL_POSITION_NED"
    assert rms(r.height_errors_m) < 0.05
    # ArduPilot's own flow-aided velocity is 0.07 m/s (std per axis) off the truth, with a 0.06 m/s bias:
    # the estimate follows it and is no worse
    reported = rms(r.reported_velocity_errors_m_s)
    assert 0.05 < reported < 0.2 and rms(r.velocity_errors_m_s) <= reported + 0.02


def test_arducopter_denied_odometry_is_a_warning_with_its_answer(caplog):
    with caplog.at_level(logging.WARNING, logger="companion.driver.mavlink"):
        r = replay_autopilot_log(data_file(AP_FLOW), load_profile("sitl-quad"))
    odometry = r.streams[mavlink.MAVLINK_MSG_ID_ODOMETRY]
    assert odometry.result == mavlink.MAV_RESULT_DENIED and odometry.reason == "No ap_message for mavlink id (331)"
    assert "stream request ODOMETRY at 30 Hz: DENIED (No ap_message for mavlink id (331))" in caplog.text
    assert r.streams[mavlink.MAVLINK_MSG_ID_ESTIMATOR_STATUS].reason == "No ap_message for mavlink id (230)"


def test_arducopter_refusals_are_shown_in_its_own_words(replays):
    reasons = [(f.command, f.reasons) for f in replays(AP_GPS).refusals]
    arm = [why for command, why in reasons if command == "MAV_CMD_COMPONENT_ARM_DISARM"]
    # the README's table: 22 refusals over 23.3 s of boot, then one after the landing
    assert [why for why, _ in itertools.groupby(arm)] == [
        "Arm: System not initialised",
        "Arm: Accels inconsistent; Arm: EKF attitude is bad; Arm: AHRS: not using configured AHRS type",
        "Arm: Accels inconsistent; Arm: EKF attitude is bad; Arm: AHRS: EKF3 still initialising",
        "Arm: Accels inconsistent", "Arm: Gyros inconsistent", "Arm: LAND mode not armable"]
    modes = {why for command, why in reasons if command == "MAV_CMD_DO_SET_MODE"}
    assert modes == {"Mode change to GUIDED failed: requires position"}


# ---- PX4 -------------------------------------------------------------------------------------------

def test_px4_odometry_in_local_ned_is_used_and_tracked(replays):
    r = replays(PX4)
    assert r.sources[Quantity.VELOCITY] == "ODOMETRY" and r.sources[Quantity.ALTITUDE] == "DISTANCE_SENSOR"
    assert rms(r.height_errors_m) < 0.05
    # PX4's own ODOMETRY velocity is 0.3 m/s rms off the SIH truth in this log (0.2-0.24 per axis, correlated
    # over ~2.5 s): the estimate cannot be better than its only velocity source, and is not worse
    reported = rms(r.reported_velocity_errors_m_s)
    assert 0.2 < reported < 0.45 and rms(r.velocity_errors_m_s) <= reported + 0.02


def test_px4_position_estimate_beats_dead_reckoning_on_its_velocity(replays):
    # PX4's GPS position stays within 0.21 m rms of SIH's truth in this log while its velocity is 0.3 m/s off:
    # on vehicle odometry the estimate dead-reckons that velocity, on vehicle-position it follows the position
    dead_reckoning = replays(PX4, "vehicle").summary()
    on_position = replays(PX4, "vehicle-position").summary()
    assert on_position["position_rms_m"] < 0.35 < 2.0 < dead_reckoning["position_rms_m"]
    # and the EKF's own velocity, from the positions, is better than PX4's reported one
    assert on_position["velocity_rms_m_s"] < 0.5 * on_position["autopilot_velocity_rms_m_s"]


def test_px4_without_the_rangefinder_height_comes_from_odometry_z_relative_to_the_ground(replays):
    r = replays(PX4, without=frozenset({"DISTANCE_SENSOR"}))
    assert r.sources[Quantity.ALTITUDE] == "ODOMETRY"
    # PX4's altitude is GPS-referenced (EKF2_HGT_REF 1): its own error against SIH is rms 0.39 m (README);
    # the +0.47 m local z on the ground is removed by the ground reference, not read as a height
    assert rms(r.height_errors_m) < 0.45 and np.max(np.abs(r.height_errors_m)) < 1.0


def test_px4_refusals_come_from_its_event_messages(replays):
    r = replays(PX4)
    refusals = [(f.command, f.result, f.reasons) for f in r.refusals]
    assert refusals == [
        ("MAV_CMD_COMPONENT_ARM_DISARM", "TEMPORARILY_REJECTED",
         "No valid local position estimate; No valid global position estimate"),
        ("MAV_CMD_DO_SET_MODE", "TEMPORARILY_REJECTED", "No offboard signal"),
        ("MAV_CMD_COMPONENT_ARM_DISARM", "TEMPORARILY_REJECTED", "No offboard signal"),   # after landing, in OFFBOARD
    ]
    texts = [text for _, text in r.events]
    assert "Failsafe activated, triggering fallback_posctrl" in texts
    assert "Armed by command_external" in texts and "Disarmed by auto_disarm_land" in texts
    assert not r.statustexts   # PX4 1.14 sent no STATUSTEXT at all


def test_the_px4_sih_scenarios_attitude_errors_are_the_recorded_px4s():
    """The scenario's attitude model (sitl.server.AttitudeError) against PX4 SIH's recorded estimate."""
    from companion.replay.autopilot_log import attitude_error_stats
    from sitl.scenario import load_scenario

    stats, imu = attitude_error_stats(data_file(PX4)), load_scenario("px4-sih").imu
    assert stats.samples > 1000
    # the recording: 0.85 deg per axis, correlated over 3.3 (roll) to 5.7 s (pitch), white 0.18-0.37 mrad
    assert min(stats.std_rad) * 0.9 <= imu.attitude_error_rad <= max(stats.std_rad) * 1.1
    assert min(stats.tau_s) <= imu.attitude_error_tau_s <= max(stats.tau_s)
    assert min(stats.white_rad) <= imu.attitude_noise_rad <= max(stats.white_rad)
    # smooth, as the model assumes: the per-sample white noise is a tiny part of the slow error
    assert max(stats.white_rad) < 0.05 * min(stats.std_rad)
    assert math.degrees(max(stats.std_rad)) < 1.0


@pytest.mark.parametrize("scenario", ["wind-moderate", "wind-strong"])
def test_the_wind_scenarios_attitude_errors_are_the_recorded_arducopters(scenario):
    from companion.replay.autopilot_log import attitude_error_stats
    from sitl.scenario import load_scenario

    imu = load_scenario(scenario).imu
    stats = [attitude_error_stats(data_file(name)) for name in (AP_GPS, AP_FLOW)]
    # the recordings: 0.053-0.073 deg, correlated over 7.5-13 s, no white part measurable
    std = [v for s in stats for v in s.std_rad]
    tau = [v for s in stats for v in s.tau_s]
    assert math.degrees(max(std)) < 0.1 and min(tau) > 5.0
    assert max(v for s in stats for v in s.white_rad) < 1e-4
    assert min(std) <= imu.attitude_error_rad <= max(std)
    assert min(tau) <= imu.attitude_error_tau_s <= max(tau) and imu.attitude_noise_rad == 0.0

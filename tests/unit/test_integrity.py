"""The integrity monitor (companion/integrity.py) and the failsafe policy (companion/policy.py): each check and
each verdict to its response, from a snapshot; properties over any sequence of verdicts."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.estimation.estimator import Estimator, InnovationWindow
from companion.integrity import (OK, Finding, InnovationStats, Level, Limits, Snapshot, Verdict, assess, chi2_quantile,
                                 nis_bound)
from companion.policy import CHOICES, Policy, PolicySettings, Response, Trigger
from profiles import load_profile

PROFILE = load_profile("sitl-quad")
LIMITS = Limits.from_profile(PROFILE)
CALM = Snapshot(lateness_s=0.001, state_finite=True, speed_m_s=1.0, height_m=2.0, velocity_std_m_s=0.05, missing=(),
                innovations=(InnovationStats("body_velocity", 2, 100, 0, 2.0),), backlog=3)


def verdict(**changes) -> Verdict:
    return assess(LIMITS, dataclasses.replace(CALM, **changes))


def test_a_calm_cycle_is_ok():
    assert verdict() == OK and OK.reason == ""


@pytest.mark.parametrize("changes, level, check, says", [
    ({"lateness_s": 0.3}, Level.UNTRUSTED, "loop", "control cycle 300 ms late"),
    ({"lateness_s": 3.0, "telemetry_age_s": 3.0}, Level.UNTRUSTED, "loop", "the loop was stopped or starved of CPU"),
    ({"flow_lost_s": 15.0}, Level.UNTRUSTED, "flow", "no good optical flow for 15 s"),
    ({"missing": ("no altitude: not measured for 1.2 s",)}, Level.UNTRUSTED, "sources", "no altitude"),
    ({"state_finite": False}, Level.UNTRUSTED, "finite", "not finite"),
    ({"velocity_std_m_s": 1.5}, Level.UNTRUSTED, "uncertainty", "velocity uncertainty 1.50 m/s"),
    ({"speed_m_s": 9.0}, Level.UNTRUSTED, "plausibility", "estimated speed 9.0 m/s"),
    ({"height_m": -0.8}, Level.UNTRUSTED, "plausibility", "below the ground"),
    ({"height_m": 12.5}, Level.UNTRUSTED, "plausibility", "above the geofence ceiling"),
    ({"innovations": (InnovationStats("body_velocity", 2, 40, 30, 50.0),)}, Level.UNTRUSTED, "innovations",
     "30 of 40 samples"),
    ({"innovations": (InnovationStats("altitude", 1, 100, 0, 20.0),)}, Level.DEGRADED, "innovations",
     "altitude: mean NIS 20.0"),
    ({"backlog": 500}, Level.DEGRADED, "backlog", "500 telemetry samples waiting"),
    ({"battery_pct": 5.0}, Level.UNTRUSTED, "battery", "battery critical: 5 % left"),
    ({"battery_pct": 12.0}, Level.DEGRADED, "battery", "battery low: 12 % left"),
    ({"input_delay_s": 0.3, "backlog": 500}, Level.UNTRUSTED, "loop", "telemetry handled 300 ms later than usual"),
    ({"distance_m": 49.0, "position_std_m": 1.5}, Level.UNTRUSTED, "fence", "at the geofence: 49.0 m from the origin"),
    ({"telemetry_age_s": 0.8, "velocity_std_m_s": 3.0, "missing": ("no attitude",)}, Level.UNTRUSTED, "link",
     "telemetry lost: nothing from the autopilot for 0.80 s"),   # what follows from the silence is not listed
])
def test_each_check_names_its_finding(changes, level, check, says):
    v = verdict(**changes)
    assert v.level is level and [f.check for f in v.findings] == [check]
    assert says in v.reason, v.reason


def test_the_input_delay_is_the_newest_samples_beyond_the_least_in_its_window():
    from companion.nodes.estimator import InputDelay
    delay = InputDelay(window_s=10.0)
    assert delay.delay_s() is None
    rng = np.random.default_rng(1)
    for k in range(500):   # 50 Hz, a link of 20-30 ms, the companion's clock 1000 s ahead of the vehicle's
        t = 0.02 * k
        delay.add(1000.0 + t + 0.02 + 0.01 * rng.random(), t)
        assert delay.delay_s() < 0.011
    for k in range(500, 525):   # starved: each sample handled 0.3 s late, and later
        t = 0.02 * k
        delay.add(1000.0 + t + 0.3 + 0.01 * (k - 500), t)
    assert delay.delay_s() == pytest.approx(0.3 + 0.24 - 0.02, abs=0.011)
    for k in range(525, 1200):  # a lasting new delay becomes the usual one once the window has passed
        t = 0.02 * k
        delay.add(1000.0 + t + 0.5, t)
    assert delay.delay_s() == pytest.approx(0.0)


def test_a_battery_at_its_threshold_or_unknown_is_no_finding():
    assert verdict(battery_pct=LIMITS.battery_return_pct) == OK and verdict(battery_pct=None) == OK
    assert verdict(battery_pct=LIMITS.battery_land_pct).level is Level.DEGRADED   # low, not yet critical


def test_too_few_samples_are_not_judged_and_the_worst_finding_sets_the_level():
    assert verdict(innovations=(InnovationStats("altitude", 1, LIMITS.min_samples - 1, 9, 1e6),)) == OK
    v = verdict(backlog=500, state_finite=False)
    assert v.level is Level.UNTRUSTED and len(v.findings) == 2 and "backlog" not in v.reason


def test_the_nis_bound_is_the_chi_square_quantile_of_the_window():
    # Wilson-Hilferty against tabulated quantiles (chi2.ppf(0.999, k): 16.27 at 3, 29.59 at 10, 45.31 at 20, 267.54
    # at 200); its error falls with the degrees of freedom
    for k, table, rel in ((3, 16.266, 0.02), (10, 29.588, 0.007), (20, 45.315, 0.003), (200, 267.54, 0.001)):
        assert chi2_quantile(0.999, k) == pytest.approx(table, rel=rel)
    stats = InnovationStats("body_velocity", 2, 100, 0, 0.0)
    assert nis_bound(LIMITS, stats) == pytest.approx(LIMITS.nis_tolerance_x * chi2_quantile(0.999, 200) / 100)


def test_a_consistent_filter_is_not_flagged_and_an_inconsistent_one_is():
    # NIS drawn as a consistent filter's (chi-square, 2 dof): no window of 100 goes past the bound in 1000 windows
    rng = np.random.default_rng(7)
    for _ in range(1000):
        mean = float(np.mean(rng.chisquare(2, 100)))
        assert verdict(innovations=(InnovationStats("body_velocity", 2, 100, 0, mean),)).level is Level.OK
    # the sensor's noise 4x its modelled standard deviation: NIS 16x
    mean = float(np.mean(16 * rng.chisquare(2, 100)))
    assert verdict(innovations=(InnovationStats("body_velocity", 2, 100, 0, mean),)).level is Level.DEGRADED


def test_the_innovation_window_slides_with_time():
    w = InnovationWindow("altitude", 1)
    for k in range(30):
        w.add(0.1 * k, 1.0 if k < 20 else 100.0, k >= 25)
        w.drop_before(0.1 * k - 1.0 + 1e-9)
    s = w.stats()
    assert (s.samples, s.gated) == (10, 5) and s.mean_nis == pytest.approx(100.0)
    w.drop_before(10.0)
    assert w.samples == 0 and w.stats().mean_nis == 0.0


def test_the_estimator_keeps_each_sensors_innovations_over_its_window():
    e = Estimator.from_profile(PROFILE, 0.0)
    for k in range(100):
        e.fuse_altitude(0.0, 0.01 * k)
    e.fuse_altitude(float("nan"), 1.0)   # never reaches the gate: not an innovation
    (stats,) = e.innovation_stats(1.0)
    assert stats.sensor == "altitude" and stats.samples == 100 and stats.gated == 0
    assert e.innovation_stats(5.0) == ()   # a sensor gone silent drops out
    assert e.finite()
    e.x[0] = math.nan
    assert not e.finite()


# ---- the policy ------------------------------------------------------------------------------------------
SETTINGS = PolicySettings.from_profile(PROFILE)
UNTRUSTED = Verdict(Level.UNTRUSTED, (Finding(Level.UNTRUSTED, "innovations", "body_velocity: gated"),))
DEGRADED = Verdict(Level.DEGRADED, (Finding(Level.DEGRADED, "backlog", "300 waiting"),))
LINK_LOST = Verdict(Level.UNTRUSTED, (Finding(Level.UNTRUSTED, "link", "telemetry lost: nothing for 0.6 s"),))
LOW = Verdict(Level.DEGRADED, (Finding(Level.DEGRADED, "battery", "battery low: 12 % left"),))
BATTERY = Verdict(Level.UNTRUSTED, (Finding(Level.UNTRUSTED, "battery", "battery critical: 5 % left"),))
BLIND = Verdict(Level.UNTRUSTED, (Finding(Level.UNTRUSTED, "sources", "no altitude: not measured for 1.0 s"),
                                  Finding(Level.UNTRUSTED, "sources", "no attitude: never measured")))


@pytest.mark.parametrize("verdicts, response", [
    ([OK], Response.FLY),
    ([DEGRADED], Response.SLOW),
    ([UNTRUSTED], Response.SLOW),                       # one bad cycle: slower, not yet the end
    ([DEGRADED, OK], Response.SLOW),                    # ok again, but not yet for recover_after_s (2 s)
    ([DEGRADED] + [OK] * 41, Response.FLY),             # 41 cycles of 50 ms: 2.05 s ok
    ([UNTRUSTED] * 20, Response.LAND),                  # 20 cycles of 50 ms = 0.95 s >= 0.3 s
    ([UNTRUSTED] * 20 + [OK] * 100, Response.LAND),     # latched
    ([UNTRUSTED, OK] * 20, Response.SLOW),              # never untrusted for 0.3 s in one piece; never ok for 2 s
    ([OK, LINK_LOST], Response.LAND),                   # a check that waited its own time: at once
    ([BLIND], Response.LAND),
    ([OK, BATTERY], Response.LAND),                     # battery critical: at once
    ([OK, LOW], Response.RETURN),                       # battery low: home, whatever the speed
    ([LOW, OK, DEGRADED, UNTRUSTED], Response.RETURN),  # latched, one bad cycle on the way changes nothing ...
    ([LOW] + [UNTRUSTED] * 20, Response.LAND),          # ... an estimate untrusted for 0.3 s lands there
    ([LOW, BATTERY], Response.LAND),                    # and so does a critical battery
])
def test_each_verdict_sequence_to_its_response(verdicts, response):
    policy = Policy(SETTINGS)
    for k, v in enumerate(verdicts):
        result = policy.update(v, 0.05 * k)
    assert result is response
    assert policy.speed_limit_m_s() == (None if response in (Response.FLY, Response.RETURN)
                                        else SETTINGS.degraded_speed_m_s)


def configured(**responses) -> PolicySettings:
    """The default settings with some triggers' responses set, as the profile's integrity.on_<trigger> keys do."""
    table = dict(SETTINGS.responses) | {Trigger(k): Response(v) for k, v in responses.items()}
    return dataclasses.replace(SETTINGS, responses=tuple(table.items()))


STALLED = Verdict(Level.UNTRUSTED, (Finding(Level.UNTRUSTED, "loop", "control cycle 2998 ms late"),))


@pytest.mark.parametrize("responses, verdicts, response", [
    ({"estimate_untrusted": "hold"}, [UNTRUSTED] * 20, Response.HOLD),
    ({"estimate_untrusted": "hold"}, [UNTRUSTED] * 20 + [OK] * 100, Response.HOLD),   # latched
    ({"estimate_untrusted": "hold"}, [BLIND], Response.HOLD),                         # a source missing
    ({"estimate_untrusted": "hold"}, [OK, BATTERY], Response.LAND),                   # a critical battery lands
    ({"estimate_untrusted": "hold"}, [LINK_LOST], Response.LAND),                     # another trigger's answer
    ({"estimate_untrusted": "hold"}, [BLIND, BATTERY], Response.HOLD),                # handed over: latched
    ({"telemetry_lost": "hold"}, [OK, LINK_LOST], Response.HOLD),
    ({"loop_stalled": "hold"}, [OK, STALLED], Response.HOLD),
    ({"loop_stalled": "hold"}, [OK, Verdict(Level.UNTRUSTED, STALLED.findings + BATTERY.findings)], Response.LAND),
    ({"battery_low": "land"}, [OK, LOW], Response.LAND),
    ({"battery_low": "slow"}, [OK, LOW], Response.SLOW),                              # flies on, capped
    ({"battery_low": "slow"}, [LOW, BATTERY], Response.LAND),
    ({"battery_low": "slow"}, [LOW] * 5 + [OK] * 41, Response.FLY),                   # charge back: not latched
    ({"battery_low": "return", "estimate_untrusted": "hold"}, [LOW] + [UNTRUSTED] * 20, Response.HOLD),
])
def test_each_configured_response(responses, verdicts, response):
    policy = Policy(configured(**responses))
    for k, v in enumerate(verdicts):
        result = policy.update(v, 0.05 * k)
    assert result is response
    assert result.ends_flight == (response in (Response.LAND, Response.HOLD))


@pytest.mark.parametrize("trigger, answer, response", [
    (Trigger.LEFT_OFFBOARD, "land", Response.LAND),
    (Trigger.LEFT_OFFBOARD, "hold", Response.HOLD),
    (Trigger.LOOP_STALLED, "hold", Response.HOLD),
    (Trigger.GCS_SILENT, "return", Response.RETURN),
    (Trigger.GCS_SILENT, "hold", Response.HOLD),
    (Trigger.NODE_FAILED, None, Response.LAND),            # not configurable: always lands
    (Trigger.MOTORS_CUT, None, Response.LAND),             # the vehicle cut its motors: always ends
    (Trigger.STOP_REQUESTED, None, Response.LAND),         # SIGINT, SIGTERM: by default the vehicle lands
    (Trigger.STOP_REQUESTED, "hold", Response.HOLD),       # or is handed over to the autopilot's hold
])
def test_each_event_to_its_configured_response(trigger, answer, response):
    policy = Policy(configured(**({trigger.value: answer} if answer else {})))
    assert policy.event("why", trigger) is response and policy.reason == "why"
    policy.update(LINK_LOST, 1.0)
    assert policy.response is (response if response.ends_flight else Response.LAND)   # ended: for good


def test_a_refused_hold_becomes_a_landing_that_says_why():
    policy = Policy(configured(estimate_untrusted="hold"))
    policy.update(BLIND, 0.0)
    assert policy.hold_refused("AUTO.LOITER: no position estimate") is Response.LAND
    assert policy.reason.endswith("the autopilot refused its hold (AUTO.LOITER: no position estimate): landing instead")
    assert policy.update(OK, 1.0) is Response.LAND


def test_every_configurable_trigger_is_a_profile_key_with_exactly_its_choices():
    import typing
    hints = typing.get_type_hints(type(PROFILE.integrity))
    for trigger, choices in CHOICES.items():
        key = f"on_{trigger.value}"
        assert [m.value for m in hints[key]] == [c.value for c in choices], trigger
        assert getattr(PROFILE.integrity, key).value == choices[0].value   # the default: the safe first


levels = st.sampled_from([OK, DEGRADED, UNTRUSTED, LINK_LOST])


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(levels, st.floats(0.001, 0.2)), min_size=1, max_size=200),
       st.sampled_from(["land", "hold"]), st.sampled_from(["land", "hold"]))
def test_no_sequence_of_verdicts_keeps_an_untrusted_estimate_in_control(sequence, on_untrusted, on_link):
    """Whatever the verdicts, the cycle intervals and the responses configured: untrusted for
    untrusted_land_after_s in one piece ends the flight (land or hold: the companion commands no more), and
    nothing after that hands the vehicle back; the companion flies faster than the degraded cap only when no
    verdict was bad, or every verdict has been OK for recover_after_s."""
    chosen = configured(estimate_untrusted=on_untrusted, telemetry_lost=on_link)
    policy, t, untrusted_since, must_land = Policy(chosen), 0.0, None, False
    ever_bad, ok_since = False, None
    for v, dt in sequence:
        t += dt
        response = policy.update(v, t)
        must_land |= v is LINK_LOST
        if v.level is Level.UNTRUSTED:
            untrusted_since = t if untrusted_since is None else untrusted_since
            must_land |= t - untrusted_since >= SETTINGS.untrusted_land_after_s
        else:
            untrusted_since = None
        if v.level is Level.OK:
            ok_since = t if ok_since is None else ok_since
        else:
            ever_bad, ok_since = True, None
        assert response.ends_flight == must_land
        may_fly = v.level is Level.OK and (not ever_bad or t - ok_since >= SETTINGS.recover_after_s)
        assert (response is Response.FLY) == (may_fly and not must_land)


def test_a_height_disagreement_is_untrusted_and_a_steady_offset_is_not():
    v = verdict(height_disagreement=(1.4, "the rangefinder and the autopilot's other height (its barometer)"))
    assert v.level is Level.UNTRUSTED and "disagree by 1.40 m" in v.reason
    assert verdict(height_disagreement=(0.4, "x")) == OK


def test_the_height_agreement_follows_a_drifting_barometer_and_catches_a_stuck_rangefinder():
    from drivers.mavlink.telemetry import HeightAgreement
    rng = np.random.default_rng(2)
    check = HeightAgreement()
    t, worst = 0.0, 0.0
    for k in range(3000):   # 60 s at 50 Hz: the barometer drifts 0.6 m and reads 0.1 m noisy; both see 2 m
        t = 0.02 * k
        check.other(2.0 + 0.01 * t + 0.1 * rng.standard_normal(), t)
        check.rangefinder(2.0 + 0.01 * rng.standard_normal(), t)
        worst = max(worst, check.value(t))
    assert worst < 0.25, worst   # half the default 0.5 m limit (the difference is smoothed: ~0.03 m of noise)
    for k in range(1, 151):     # the rangefinder sticks at 2 m while the vehicle sinks at 1 m/s
        t += 0.02
        check.other(2.0 + 0.6 - 1.0 * 0.02 * k, t)
        check.rangefinder(2.0, t)
    assert check.value(t) > 2.5
    assert check.value(t + 1.0) is None   # both silent: no verdict


def test_a_long_run_of_gated_samples_is_untrusted_going_on_or_ended():
    v = verdict(innovations=(InnovationStats("velocity_ned", 2, 100, 14, 10.0, jump_after_s=0.28),))
    assert v.level is Level.UNTRUSTED and "rejected by the EKF gate for 0.28 s, then fused" in v.reason
    v = verdict(innovations=(InnovationStats("velocity_ned", 2, 100, 14, 10.0, gated_run_s=0.3),))
    assert v.level is Level.UNTRUSTED and "for the last 0.30 s" in v.reason
    assert verdict(innovations=(InnovationStats("velocity_ned", 2, 100, 5, 3.0, gated_run_s=0.1),)) == OK


def test_the_estimator_times_the_gated_runs_in_the_window():
    e = Estimator.from_profile(PROFILE, 0.0)
    for k in range(60):   # from 1 s the velocity reads 3 m/s while the vehicle hovers: gated
        e.predict_to(0.02 * k)
        e.fuse_velocity_ned(0.0 if k < 50 else 3.0, 0.0, 0.02 * k)
    stats = {s.sensor: s for s in e.innovation_stats(1.2)}["velocity_ned"]
    assert stats.gated_run_s == pytest.approx(0.18) and stats.jump_after_s == 0.0
    for k in range(60, 100):   # until the grown covariance lets it in after 0.28 s: the estimate jumps to 3 m/s
        e.predict_to(0.02 * k)
        e.fuse_velocity_ned(3.0, 0.0, 0.02 * k)
    stats = {s.sensor: s for s in e.innovation_stats(2.0)}["velocity_ned"]
    assert stats.gated_run_s == 0.0 and stats.jump_after_s == pytest.approx(0.28) and stats.gated == 14
    assert {s.sensor: s for s in e.innovation_stats(3.4)}["velocity_ned"].jump_after_s == 0.0   # out of the window


def test_the_landing_reason_is_the_flights_outcome():
    policy = Policy(SETTINGS)
    policy.update(BLIND, 0.0)
    assert policy.reason == "flying blind: no altitude: not measured for 1.0 s; no attitude: never measured"
    policy = Policy(SETTINGS)
    for k in range(10):
        policy.update(UNTRUSTED, 0.05 * k)
    assert policy.reason == "estimate untrusted for 0.3 s: body_velocity: gated"
    policy = Policy(SETTINGS)
    assert policy.event("the vehicle left offboard control (now hovering)") is Response.LAND
    policy.update(LINK_LOST, 1.0)
    assert policy.reason == "the vehicle left offboard control (now hovering)"   # the first reason stays


def test_a_rangefinder_stuck_on_one_reading_while_the_other_height_moves_is_a_sensor_fault():
    from drivers.mavlink.telemetry import HeightAgreement
    rng = np.random.default_rng(3)
    check, t = HeightAgreement(), 0.0
    for k in range(1500):   # 30 s of hover: a live rangefinder (2 cm noise, whole centimetres) beside a barometer
        t = 0.02 * k
        check.other(2.0 + 0.1 * rng.standard_normal(), t)
        check.rangefinder(2.0, t, round(2.0 + 0.02 * rng.standard_normal(), 2))
        assert check.stuck_now(t) is None
    for k in range(1, 40):  # it sticks at 2.00 m while the vehicle sinks at 0.5 m/s
        t += 0.02
        check.other(2.0 - 0.5 * 0.02 * k, t)
        check.rangefinder(2.0, t, 2.0)
    assert "stuck" in (check.stuck_now(t) or "")
    assert check.stuck_now(t + 1.0) is None   # silent: no verdict
    check = HeightAgreement()
    for k in range(1500):   # a noise-free rangefinder holding 2.00 m while the barometer drifts 0.5 m in 30 s
        t = 0.02 * k
        check.other(2.0 + 0.5 * t / 30, t)
        check.rangefinder(2.0, t, 2.0)
        assert check.stuck_now(t) is None, t   # a drift of 1.7 cm/s is no fall
    check.live()                              # a reading out of range (or at its edge): alive
    assert check.stuck_now(t) is None
    v = verdict(sensor_faults=("the rangefinder has read 2.00 m for 0.6 s while the other height moved 0.20 m: stuck",))
    assert v.level is Level.UNTRUSTED and v.findings[0].check == "sensor"
    policy = Policy(SETTINGS)
    assert policy.update(v, 0.0) is Response.LAND and "stuck" in policy.reason


def test_each_finding_flies_in_its_own_reduced_envelope():
    """integrity.reduced_envelope: per check a horizontal and a vertical cap; several findings, the smallest of
    each; a check it does not name caps the horizontal speed at degraded_speed_m_s only."""
    import dataclasses
    from companion.policy import FULL, Envelope
    settings = dataclasses.replace(SETTINGS, reductions=(("innovations", Envelope(0.8, 0.5)),
                                                         ("backlog", Envelope(0.4, None))))
    policy = Policy(settings)
    assert policy.limits() == FULL
    nis = Finding(Level.DEGRADED, "innovations", "altitude: mean NIS 9.1")
    policy.update(Verdict(Level.DEGRADED, (nis,)), 0.0)
    assert policy.response is Response.SLOW and policy.limits() == Envelope(0.8, 0.5)
    both = Verdict(Level.DEGRADED, (nis, Finding(Level.DEGRADED, "backlog", "300 waiting")))
    policy.update(both, 0.05)
    assert policy.limits() == Envelope(0.4, 0.5)
    policy.update(Verdict(Level.UNTRUSTED, (Finding(Level.UNTRUSTED, "uncertainty", "velocity std 1.2"),)), 0.1)
    assert policy.limits() == Envelope(settings.degraded_speed_m_s, None)   # not named: the horizontal cap only
    policy.update(DEGRADED, 0.15)
    policy.update(OK, 0.2)                                                  # recovering: the envelope it slowed to
    assert policy.response is Response.SLOW and policy.limits() == Envelope(0.4, None)
    policy.update(OK, 0.2 + settings.recover_after_s)
    assert policy.response is Response.FLY and policy.limits() == FULL


def test_the_shipped_reduced_envelope_holds_the_climb_while_a_height_is_in_doubt():
    policy = Policy(SETTINGS)
    policy.update(Verdict(Level.UNTRUSTED, (Finding(Level.UNTRUSTED, "plausibility", "rangefinder and barometer "
                                                                                    "disagree by 0.8 m"),)), 0.0)
    assert policy.limits().speed_m_s == 0.5 and policy.limits().climb_m_s == 0.3   # profiles/schema.py defaults


def test_a_check_named_twice_in_the_reduced_envelope_is_rejected(tmp_path):
    import yaml
    from companion.config import ConfigError
    from companion.config.schema import to_mapping
    data = to_mapping(PROFILE)
    data["integrity"]["reduced_envelope"] = [{"check": "backlog", "speed_m_s": 0.3},
                                             {"check": "backlog", "speed_m_s": 0.2}]
    path = tmp_path / "twice.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match="reduced_envelope.*backlog more than once"):
        load_profile(path)
    data["integrity"]["reduced_envelope"] = [{"check": "backlogs", "speed_m_s": 0.3}]
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError, match="backlogs"):
        load_profile(path)

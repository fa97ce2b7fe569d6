import dataclasses
import math

import numpy as np
import pytest

from companion.estimation import ekf
from companion.estimation.estimator import Estimator
from companion.estimation.models.base import Rejection
from companion.estimation.models.mm_altitude import AltitudeModel, altitude_from_range
from companion.estimation.models.mm_attitude import AttitudeModel
from companion.estimation.models.mm_body_velocity import BodyVelocityModel
from companion.estimation.models.mm_yaw import YawModel
from companion.estimation.state import DIM, PITCH, VE, VN, WE, WN, YAW
from profiles import load_profile

MODEL = ekf.ProcessModel(tilt_accel_gain=2.0, drag_linear_per_s=0.97, drag_quadratic_per_m=0.24, accel_noise_m_s2=0.5,
                         vertical_accel_noise_m_s2=1.0, attitude_rate_noise_rad_s=0.5, yaw_rate_noise_rad_s=0.2,
                         attitude_reversion_tau_s=0.05)


def random_state(rng):
    x = rng.normal(size=DIM)
    x[6:8] *= 0.2
    x[YAW] = rng.uniform(-math.pi, math.pi)
    return x


def finite_difference(fn, x, eps=1e-6):
    base = fn(x)
    jac = np.zeros((len(base), len(x)))
    for i in range(len(x)):
        dx = np.zeros_like(x)
        dx[i] = eps
        jac[:, i] = (fn(x + dx) - fn(x - dx)) / (2 * eps)
    return jac


@pytest.mark.parametrize("model", [BodyVelocityModel(3.0), AltitudeModel(0.0, 10.0), YawModel(), AttitudeModel()],
                         ids=lambda m: m.name)
def test_measurement_jacobians_match_finite_differences(model):
    rng = np.random.default_rng(1)
    for _ in range(5):
        x = random_state(rng)
        assert model.jacobian(x) == pytest.approx(finite_difference(model.h, x), abs=1e-6)


def test_transition_jacobian_matches_finite_differences():
    rng = np.random.default_rng(2)
    dt = 0.01
    for _ in range(5):
        x = random_state(rng)

        def one_step(state):
            return ekf.predict(state, np.eye(DIM), dt, MODEL)[0]
        numeric = finite_difference(one_step, x)
        numeric[YAW, YAW] = 1.0  # wrap_pi makes yaw's own derivative exactly 1 away from +-pi
        assert ekf.transition_jacobian(x, MODEL, dt) == pytest.approx(numeric, abs=1e-6)

        def one_step_grounded(state):
            return ekf.predict(state, np.eye(DIM), dt, MODEL, grounded=True)[0]
        numeric = finite_difference(one_step_grounded, x)
        numeric[YAW, YAW] = 1.0
        assert ekf.transition_jacobian(x, MODEL, dt, grounded=True) == pytest.approx(numeric, abs=1e-6)


def test_predict_is_the_point_mass_model():
    # Given a level vehicle at 1 m/s north, friction decelerates it: dv/dt = -(k_lin + k_quad |v|) v.
    x = np.zeros(DIM)
    x[VN] = 1.0
    x1, _ = ekf.predict(x, np.eye(DIM) * 0.01, 0.001, MODEL)
    assert (x1[VN] - 1.0) / 0.001 == pytest.approx(-(0.97 + 0.24), rel=1e-6)
    # Nose down 5 deg facing east accelerates east.
    x = np.zeros(DIM)
    x[7], x[YAW] = math.radians(-5.0), math.pi / 2
    x1, _ = ekf.predict(x, np.eye(DIM), 0.001, MODEL)
    assert x1[VE] > 0.0 and abs(x1[VN]) < 1e-9


def test_chi_square_thresholds():
    assert ekf.chi2_threshold(0.99, 1) == pytest.approx(6.6349, abs=1e-3)
    assert ekf.chi2_threshold(0.99, 2) == pytest.approx(9.2103, abs=1e-3)
    assert ekf.chi2_threshold(0.95, 1) == pytest.approx(3.8415, abs=1e-3)


def test_gate_uses_the_inverse_innovation_covariance():
    x, P = np.zeros(DIM), np.eye(DIM) * 0.01
    model = YawModel()
    R = np.array([[0.01]])
    result = ekf.update(x, P, model, np.array([0.3]), R, gate_chi2=None)
    # nu^2 / S with S = 0.02; the original's nu S nu would be 0.0018
    assert result.mahalanobis_sq == pytest.approx(0.3 ** 2 / 0.02)
    gated = ekf.update(x, P, model, np.array([0.3]), R, gate_chi2=3.84)
    assert gated.rejection is Rejection.GATED and gated.x is x


def test_rejects_non_finite_and_out_of_range_measurements():
    x, P = np.zeros(DIM), np.eye(DIM)
    assert ekf.update(x, P, BodyVelocityModel(2.0), np.array([np.nan, 0.0]), np.eye(2), None).rejection is Rejection.NON_FINITE
    assert ekf.update(x, P, BodyVelocityModel(2.0), np.array([2.5, 0.0]), np.eye(2), None).rejection is Rejection.OUT_OF_RANGE
    assert ekf.update(x, P, AltitudeModel(0.0, 5.0), np.array([7.0]), np.eye(1), None).rejection is Rejection.OUT_OF_RANGE
    assert ekf.update(x, P, AttitudeModel(), np.array([2.0, 0.0]), np.eye(2), None).rejection is Rejection.OUT_OF_RANGE


def test_yaw_residual_wraps():
    x = np.zeros(DIM)
    x[YAW] = math.radians(179.0)
    result = ekf.update(x, np.eye(DIM), YawModel(), np.array([math.radians(-179.0)]), np.eye(1) * 1e-4, None)
    assert result.x[YAW] == pytest.approx(math.radians(-179.0), abs=math.radians(0.5))


def test_body_velocity_fusion_recovers_world_velocity_at_any_heading():
    profile = load_profile("ardrone2")
    est = Estimator.from_profile(profile, 0.0, yaw_rad=math.radians(120.0))
    est.P[YAW, YAW] = 1e-6
    for k in range(1, 60):
        t = k * 0.03
        est.fuse_attitude(0.0, 0.0, t)
        est.fuse_yaw(math.radians(120.0), t)
        # moving 1 m/s forward, heading 120 deg: world velocity (cos 120, sin 120)
        est.fuse_body_velocity(1.0, 0.0, t)
    assert est.x[VN] == pytest.approx(math.cos(math.radians(120.0)), abs=0.05)
    assert est.x[VE] == pytest.approx(math.sin(math.radians(120.0)), abs=0.05)


def test_persistent_gating_resets_instead_of_locking_out():
    profile = load_profile("ardrone2")
    est = Estimator.from_profile(profile, 0.0)
    # Overconfident and with almost no process noise, a real 1.5 m/s would be gated for ever.
    est.process = dataclasses.replace(est.process, accel_noise_m_s2=1e-4, attitude_rate_noise_rad_s=1e-4)
    est.P[VN, VN] = est.P[VE, VE] = 1e-6
    for k in range(1, 40):
        est.fuse_body_velocity(1.5, 0.0, k * 0.03)
    assert est.rejections[("body_velocity", Rejection.GATED)] >= 1
    assert est.rejections[("body_velocity", "gate reset")] >= 1
    assert est.x[VN] > 0.5  # locked out it would still be ~0; one ungated update moves it most of the way


def test_altitude_from_range_corrects_tilt():
    assert altitude_from_range(2.0, math.radians(10), 0.0) == pytest.approx(2.0 * math.cos(math.radians(10)))


def test_predict_and_update_match_filterpy():
    # The covariance algebra is written out for speed (ekf.py); filterpy's general routines are the reference.
    from filterpy.kalman import predict as kf_predict
    from filterpy.kalman import update as kf_update
    rng = np.random.default_rng(7)
    for _ in range(20):
        x = random_state(rng)
        A = rng.normal(size=(DIM, DIM))
        P = A @ A.T * 0.1 + np.eye(DIM) * 0.01
        dt = 0.01
        x1, P1 = ekf.predict(x, P, dt, MODEL)
        _, P_ref = kf_predict(x, P, ekf.transition_jacobian(x, MODEL, dt), ekf.process_noise(MODEL, dt))
        assert P1 == pytest.approx(0.5 * (P_ref + P_ref.T), abs=1e-12)
        for model, z in ((AttitudeModel(), np.array([0.05, -0.03])), (BodyVelocityModel(5.0), np.array([0.4, -0.2])),
                         (AltitudeModel(-1.0, 10.0), np.array([1.2]))):
            R = np.eye(len(z)) * 0.04
            result = ekf.update(x1, P1, model, z, R, None)
            H = model.jacobian(x1)
            x_ref, P_ref = kf_update(x1, P1, H @ x1 + model.residual(z, model.h(x1)), R, H)
            x_ref = np.asarray(x_ref, dtype=float)
            x_ref[YAW] = math.remainder(x_ref[YAW], 2 * math.pi)   # the EKF keeps yaw wrapped
            assert result.x == pytest.approx(x_ref, abs=1e-12)
            assert result.P == pytest.approx(0.5 * (P_ref + P_ref.T), abs=1e-12)


def _accelerating_flight(delay_s, stamp_at_capture):
    """Accelerating north from rest (pitch -5 deg); body-velocity samples 33 ms apart, each ``delay_s`` old when
    fused, stamped with its capture time (or with the fuse time). Returns (estimated, true) north velocity at the
    end, and the gate rejections."""
    profile = load_profile("sitl-quad")
    est = Estimator.from_profile(profile, 0.0)
    pitch, dt = math.radians(-5.0), 0.01
    truth = np.zeros(DIM)
    truth[PITCH] = pitch
    history = [(0.0, 0.0)]
    next_sample = 0.033
    for k in range(1, 151):
        t = k * dt
        truth[VN:VE + 1] += ekf.horizontal_acceleration(truth, est.process) * dt   # the filter's own model
        history.append((t, float(truth[VN])))
        est.fuse_attitude(0.0, pitch, t)
        est.fuse_yaw(0.0, t)
        if t >= next_sample + delay_s - 1e-9:
            captured = min(history, key=lambda h: abs(h[0] - next_sample))
            est.fuse_body_velocity(captured[1], 0.0, next_sample if stamp_at_capture else t)
            next_sample += 0.033
    return float(est.x[VN]), float(truth[VN]), sum(v for (name, _), v in est.rejections.items() if name == "body_velocity")


def test_a_delayed_velocity_is_compared_with_the_state_at_its_capture_time():
    # 40 ms: a flow sample's age when fused (half a frame interval plus processing; flight.csv meas_* columns)
    compensated, truth, gated = _accelerating_flight(0.04, stamp_at_capture=True)
    naive, _, _ = _accelerating_flight(0.04, stamp_at_capture=False)
    assert gated == 0
    assert abs(compensated - truth) < abs(naive - truth) / 3   # the lag's bias (a x 40 ms) mostly gone
    assert abs(naive - truth) > 0.02                           # ... and it was there to remove


def _hover_in_wind(wind_ne_m_s, estimation_overrides=None, duration_s=20.0):
    """A vehicle holding still in a steady wind: the tilt that balances the friction of the air going past it,
    attitude and yaw at 100 Hz, a zero velocity measured at 30 Hz (the ODOMETRY rate). Returns the estimator."""
    profile = load_profile("sitl-quad")
    if estimation_overrides:
        profile = dataclasses.replace(profile, estimation=dataclasses.replace(profile.estimation, **estimation_overrides))
    est = Estimator.from_profile(profile, 0.0, position_ned_m=(0.0, 0.0, -2.0))   # 2 m up: in the air
    air = -np.asarray(wind_ne_m_s, dtype=float)     # v - w with v = 0
    m = est.process
    k = m.drag_linear_per_s + m.drag_quadratic_per_m * float(np.hypot(*air))
    thrust_ne = k * air                              # the tilt's acceleration cancels the friction
    g = m.tilt_accel_gain * 9.80665
    pitch, roll = math.asin(-thrust_ne[0] / g), math.asin(thrust_ne[1] / g)   # facing north
    next_velocity = 0.0
    for i in range(1, int(duration_s * 100) + 1):
        t = i / 100
        est.fuse_attitude(roll, pitch, t)
        est.fuse_yaw(0.0, t)
        if t >= next_velocity - 1e-9:
            est.fuse_velocity_ned(0.0, 0.0, t)
            next_velocity += 1 / 30
    return est


def test_the_filter_finds_a_steady_wind_from_the_tilt_that_holds_the_vehicle_still():
    est = _hover_in_wind((3.0, -2.0))
    e = est.estimate()
    # 0.1 m/s: a small fraction of the 0.5 m/s target; here the model is exact, so only the
    # filter's convergence over 20 s limits it
    assert e.wind_ne_m_s == pytest.approx((3.0, -2.0), abs=0.1)
    assert e.wind_std_m_s < 0.5
    assert max(abs(v) for v in e.velocity_ned_m_s[:2]) < 0.01


def test_without_the_wind_state_the_same_hover_biases_the_velocity_estimate():
    # The original's model (no wind): the tilt predicts an acceleration the measurements keep correcting, so
    # the estimate sits off the measured zero, pushed where the tilt pushes: against the wind (issue 13's bias,
    # ~0.05 m/s per axis in 6 m/s of wind; here -0.020 / +0.013 m/s)
    est = _hover_in_wind((3.0, -2.0), {"wind_walk_m_s_per_sqrt_s": 0.0, "initial_wind_std_m_s": 0.0})
    e = est.estimate()
    assert e.wind_ne_m_s == (0.0, 0.0)
    assert e.velocity_ned_m_s[0] < -0.015 and e.velocity_ned_m_s[1] > 0.008


def test_on_the_ground_no_wind_acts_and_none_is_learnt():
    # Landed and level in a wind the filter believes in: the ground holds the vehicle, so the model must not
    # predict it blown away (at touchdown in 6 m/s that gated the velocity for 0.3 s), nor learn from it.
    x = np.zeros(DIM)
    x[WN], x[WE] = 4.0, -3.0
    P = np.eye(DIM) * 0.01
    x_air, _ = ekf.predict(x, P, 0.1, MODEL)
    x_ground, P_ground = ekf.predict(x, P, 0.1, MODEL, grounded=True)
    assert x_air[VN] > 0.1 and x_air[VE] < -0.1          # in the air the wind drags it along
    assert x_ground[VN] == 0.0 and x_ground[VE] == 0.0
    assert P_ground[VN, WN] == 0.0 and P_ground[VE, WE] == 0.0   # nothing couples the wind to what is measured
    est = Estimator.from_profile(load_profile("sitl-quad"), 0.0)
    assert est.grounded                                   # at the take-off point, height 0
    est.x[2] = -1.0
    assert not est.grounded
    est.landed = True
    assert est.grounded


def test_poor_flow_is_not_fused_and_the_estimate_holds_through_a_textureless_patch():
    # Over a textureless floor the flow reads the vehicle near still at low quality (the corridor over the SITL's
    # textureless patch: 0.03-0.14). Fused with its noise widened 1 / quality it pulled the estimate from 1.9 to
    # 0.25 m/s within 0.6 s while the vehicle flew on at 1.9. Below flow.low_quality_norm it is not fused (PX4's
    # EKF2_OF_QMIN): the estimate dead-reckons on the attitude. Level flight at 1.9 m/s, nose down against the drag.
    from companion.estimation.fusion import VELOCITY, SampleFusion
    from companion.messages import AltitudeSample, AttitudeSample, BodyVelocitySample
    profile = load_profile("ardrone2")
    e = profile.estimation
    speed = 1.9
    drag = (e.drag_linear_per_s + e.drag_quadratic_per_m * speed) * speed
    pitch = -math.asin(drag / (e.tilt_accel_gain * 9.80665))
    fusion = SampleFusion(profile, "flow")
    threshold = profile.flow.low_quality_norm

    def fly(t0, t1, flow_m_s, quality):
        for k in range(int(round((t1 - t0) * 300))):   # attitude at 100 Hz, flow at 30 Hz, height at 20 Hz
            t = t0 + k / 300.0
            if k % 3 == 0:
                fusion.fuse(AttitudeSample(stamp_s=t, roll_rad=0.0, pitch_rad=pitch, yaw_rad=0.0))
            if k % 10 == 0:
                fusion.fuse(BodyVelocitySample(stamp_s=t, forward_m_s=flow_m_s, right_m_s=0.0, quality_norm=quality,
                                               source="flow"))
            if k % 15 == 0:
                fusion.fuse(AltitudeSample(stamp_s=t, altitude_m=2.0))

    fly(0.0, 5.0, speed, 1.0)
    assert fusion.estimator.estimate().velocity_ned_m_s[0] == pytest.approx(speed, abs=0.05)
    fused = fusion.fused_s[VELOCITY]
    fly(5.0, 5.6, 0.05, 0.5 * threshold)
    assert fusion.fused_s[VELOCITY] == fused                      # none of the poor samples went in
    assert "below flow.low_quality_norm" in fusion.rejected[VELOCITY]
    # the attitude holds the speed (the model's drag balanced by the tilt): within 0.1 m/s, not the flow's 0.05
    assert fusion.estimator.estimate().velocity_ned_m_s[0] == pytest.approx(speed, abs=0.1)
    # at the threshold the flow is fused again, its noise widened 1 / quality
    fly(5.6, 5.7, speed, threshold)
    assert fusion.fused_s[VELOCITY] > fused


def test_on_the_ground_the_velocity_is_zero_whatever_a_sensor_reads():
    # A zero-velocity update while the vehicle says it is landed: the camera a few centimetres off the floor reads
    # nothing (poor flow: not fused), and the velocity's uncertainty grew unmeasured for the seconds before take-off;
    # the first good flow sample after lift-off then moved the estimate 0.6 m through the position-velocity
    # correlation (the Table 1 square on flow: d_mean 0.37 m on truth for 0.08).
    from companion.estimation.fusion import SampleFusion
    from companion.messages import AttitudeSample, BodyVelocitySample
    profile = load_profile("ardrone2")
    for quality, reading in ((0.05, 0.0), (1.0, 0.4)):   # a blind camera, a sensor that reads motion on the ground
        fusion = SampleFusion(profile, "flow")
        fusion.fuse(AttitudeSample(stamp_s=0.0, roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0))
        fusion.estimator.landed = True
        for k in range(1, 301):   # 10 s on the ground, flow at 30 Hz
            t = k / 30.0
            fusion.fuse(AttitudeSample(stamp_s=t, roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0))
            fusion.fuse(BodyVelocitySample(stamp_s=t, forward_m_s=reading, right_m_s=0.0, quality_norm=quality,
                                           source="flow"))
        estimate = fusion.estimator.estimate()
        assert math.hypot(*estimate.velocity_ned_m_s[:2]) < 1e-3
        assert math.hypot(*estimate.position_ned_m[:2]) < 1e-3
        # the velocity known to the zero update's noise (0.067 m/s an axis; both axes together within 2x), not
        # grown unmeasured (accel_noise 0.5 m/s^2 over 10 s: about 1.6 m/s)
        assert estimate.velocity_std_m_s < 2.0 * profile.estimation.body_velocity_std_m_s

import math

import pytest

from companion.control.filters import DerivativeState, LowPassState, filtered_derivative_step, low_pass_step
from companion.control.pid import DERIVATIVE_WEIGHTS, Gains, PidState, filtered_difference, pid_step


def test_derivative_weights_are_the_originals_and_sum_to_one():
    assert DERIVATIVE_WEIGHTS == pytest.approx((1 / 3, 4 / 15, 1 / 5, 2 / 15, 1 / 15))
    assert sum(DERIVATIVE_WEIGHTS) == pytest.approx(1.0)


def test_filtered_derivative_of_a_ramp_is_its_slope():
    # Given a ramp error e = 2 t sampled at 0.03 s, the weighted differences all equal the slope.
    state, gains = PidState(), Gains(0.0, 0.0, 1.0)
    for k in range(10):
        state, out = pid_step(gains, None, state, 2.0 * 0.03 * k, 0.03)
    assert out == pytest.approx(2.0)


def test_filtered_derivative_of_a_step_follows_the_weights():
    # A unit step at the second sample gives one difference of 1/dt, then it slides through the weights.
    dt = 0.1
    state, gains = PidState(), Gains(0.0, 0.0, 1.0)
    state, _ = pid_step(gains, None, state, 0.0, dt)
    outputs = []
    for _ in range(6):
        state, out = pid_step(gains, None, state, 1.0, dt)
        outputs.append(out)
    # While fewer than five differences exist the weights are renormalised.
    assert outputs[0] == pytest.approx(10.0)                      # only the step difference
    w = DERIVATIVE_WEIGHTS
    assert outputs[1] == pytest.approx(10.0 * w[1] / (w[0] + w[1]))
    assert outputs[4] == pytest.approx(10.0 * w[4])               # five differences, step is the oldest
    assert outputs[5] == pytest.approx(0.0)                       # the step has left the window
    assert filtered_difference(()) == 0.0


def test_anti_windup_stops_integrating_while_saturated_and_recovers():
    gains, limit = Gains(0.0, 1.0, 0.0), 1.0
    state = PidState()
    # Given a large constant error, the integral term grows only until it reaches the limit.
    for _ in range(100):
        state, out = pid_step(gains, limit, state, 5.0, 0.1)
    assert out == pytest.approx(limit)
    assert gains.ki * state.integral < limit + 5.0 * 0.1 + 1e-9   # at most one step past the limit
    wound = state.integral
    # When the error reverses, integration resumes at once (it points back inside).
    state, out = pid_step(gains, limit, state, -1.0, 0.1)
    assert state.integral == pytest.approx(wound - 0.1)
    # Without anti-windup the same history would have integrated 50 units.
    assert wound < 2.0


def test_output_is_clamped_and_zero_dt_keeps_state():
    state, out = pid_step(Gains(10.0), 0.5, PidState(), 1.0, 0.1)
    assert out == 0.5
    same, again = pid_step(Gains(10.0), 0.5, state, -3.0, 0.0)
    assert same is state and again == out


@pytest.mark.parametrize("dt", [0.001, 0.01, 0.05])
def test_low_pass_reaches_95_percent_at_its_response_time(dt):
    tr = 0.3
    state = low_pass_step(LowPassState(), 0.0, dt, tr)
    for _ in range(int(round(tr / dt))):
        state = low_pass_step(state, 1.0, dt, tr)
    assert state.output == pytest.approx(1.0 - math.exp(-3.0), abs=1e-9)


def test_filtered_derivative_converges_to_the_rate():
    state = DerivativeState()
    for k in range(300):
        state = filtered_derivative_step(state, 0.5 * k * 0.01, 0.01, 0.3)
    assert state.filtered.output == pytest.approx(0.5, rel=1e-3)


def test_a_step_within_a_millisecond_takes_no_difference_and_the_next_spans_both():
    # A timer cycle and a measurement's cycle of the same instant, 0.1 ms apart, with 3 mrad of noise between them:
    # the difference over 0.1 ms would be 30 rad/s and, with kd 0.117, the whole yaw-rate limit (the Pelican's
    # flight swung its yaw command from limit to limit)
    from companion.control.pid import MIN_DIFFERENCE_S
    gains = Gains(kp=1.0, ki=0.0, kd=0.117)
    state, _ = pid_step(gains, 0.7, PidState(), 0.0, 0.02)
    state, out = pid_step(gains, 0.7, state, 0.003, 1e-4)
    assert 1e-4 < MIN_DIFFERENCE_S
    assert out == pytest.approx(0.003)               # proportional only: no difference taken
    state, out = pid_step(gains, 0.7, state, 0.004, 0.02)
    # the difference spans both steps: (0.004 - 0.0) / 0.0201
    assert state.differences[0] == pytest.approx(0.004 / 0.0201)
    assert out == pytest.approx(0.004 + 0.117 * 0.004 / 0.0201)

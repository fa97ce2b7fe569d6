"""PID with the original's filtered derivative and conditional-integration anti-windup (PID.cpp). Pure.

* Derivative: a linearly weighted average of the last five finite differences of the error, weights
  5/15, 4/15, 3/15, 2/15, 1/15 (newest first), renormalised while fewer than five exist. It acts on the
  error, as in the original.
* Anti-windup: the integral grows only while |ki I| is inside the output limit, or when the error
  drives it back inside.
* Output: kp e + ki I + kd de, clamped to +-limit.
* A step shorter than ``MIN_DIFFERENCE_S`` (two control cycles within a millisecond: a timer cycle and a
  measurement's cycle of the same instant) updates the proportional and integral parts but takes no finite
  difference: the derivative over it would be the error's noise divided by microseconds (in flight it swung
  the Pelican's yaw-rate command from one limit to the other). The next difference spans the whole time since
  the last one taken.
"""

from __future__ import annotations

from dataclasses import dataclass

DERIVATIVE_WEIGHTS = (5.0 / 15.0, 4.0 / 15.0, 3.0 / 15.0, 2.0 / 15.0, 1.0 / 15.0)
MIN_DIFFERENCE_S = 1e-3


@dataclass(frozen=True, slots=True)
class Gains:
    kp: float
    ki: float = 0.0
    kd: float = 0.0


@dataclass(frozen=True, slots=True)
class PidState:
    integral: float = 0.0
    last_error: float | None = None
    differences: tuple[float, ...] = ()  # newest first, at most five
    output: float = 0.0
    since_s: float = 0.0                 # time since last_error was taken


def filtered_difference(differences: tuple[float, ...]) -> float:
    """Weighted average of the stored finite differences (newest first)."""
    if not differences:
        return 0.0
    weights = DERIVATIVE_WEIGHTS[: len(differences)]
    return sum(w * d for w, d in zip(weights, differences)) / sum(weights)


def pid_step(gains: Gains, limit: float | None, state: PidState, error: float, dt_s: float) -> tuple[PidState, float]:
    """Advance the PID by ``dt_s`` with the new ``error``; return the new state and the clamped output."""
    if dt_s <= 0.0:
        return state, state.output
    differences, last_error = state.differences, error
    since_s = state.since_s + dt_s
    if state.last_error is not None:
        if since_s >= MIN_DIFFERENCE_S:
            differences = ((error - state.last_error) / since_s,) + differences[:4]
            since_s = 0.0
        else:
            last_error = state.last_error   # too soon for a difference: the next one spans this step too
    else:
        since_s = 0.0
    integral = state.integral
    integral_term = gains.ki * integral
    if limit is None or abs(integral_term) < limit or integral_term * gains.ki * error < 0.0:
        integral = integral + error * dt_s
    output = gains.kp * error + gains.ki * integral + gains.kd * filtered_difference(differences)
    if limit is not None:
        output = max(-limit, min(limit, output))
    return PidState(integral, last_error, differences, output, since_s), output

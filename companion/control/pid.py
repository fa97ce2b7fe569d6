"""PID with the original's filtered derivative and conditional-integration anti-windup (PID.cpp). Pure.

* Derivative: a linearly weighted average of the last five finite differences of the error, weights
  5/15, 4/15, 3/15, 2/15, 1/15 (newest first), renormalised while fewer than five exist. It acts on the
  error, as in the original.
* Anti-windup: the integral grows only while |ki I| is inside the output limit, or when the error
  drives it back inside.
* Output: kp e + ki I + kd de, clamped to +-limit.
"""

from __future__ import annotations

from dataclasses import dataclass

DERIVATIVE_WEIGHTS = (5.0 / 15.0, 4.0 / 15.0, 3.0 / 15.0, 2.0 / 15.0, 1.0 / 15.0)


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
    differences = state.differences
    if state.last_error is not None:
        differences = ((error - state.last_error) / dt_s,) + differences[:4]
    integral = state.integral
    integral_term = gains.ki * integral
    if limit is None or abs(integral_term) < limit or integral_term * gains.ki * error < 0.0:
        integral = integral + error * dt_s
    output = gains.kp * error + gains.ki * integral + gains.kd * filtered_difference(differences)
    if limit is not None:
        output = max(-limit, min(limit, output))
    return PidState(integral, error, differences, output), output

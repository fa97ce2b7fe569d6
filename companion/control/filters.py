"""First-order low-pass filter and filtered derivative (original LowPassFilter.cpp, FilteredDerivative.cpp). Pure.

The filter is parameterised by its 95 % response time ``tr_s``: y += (1 - a) (u - y) with
a = exp(-3 dt / tr), so a step reaches 95 % (1 - e^-3) after tr seconds regardless of the rate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class LowPassState:
    output: float = 0.0
    initialised: bool = False


def low_pass_step(state: LowPassState, value: float, dt_s: float, tr_s: float) -> LowPassState:
    """One step of the first-order filter; the first sample initialises the output."""
    if not state.initialised:
        return LowPassState(value, True)
    if dt_s <= 0.0:
        return state
    keep = math.exp(-3.0 * dt_s / tr_s)
    return LowPassState(keep * state.output + (1.0 - keep) * value, True)


@dataclass(frozen=True, slots=True)
class DerivativeState:
    previous: float | None = None
    filtered: LowPassState = LowPassState(0.0, True)


def filtered_derivative_step(state: DerivativeState, value: float, dt_s: float, tr_s: float) -> DerivativeState:
    """Finite difference (x_k - x_{k-1}) / dt followed by the low-pass filter; starts from zero rate."""
    if state.previous is None or dt_s <= 0.0:
        return DerivativeState(value, state.filtered)
    rate = (value - state.previous) / dt_s
    return DerivativeState(value, low_pass_step(state.filtered, rate, dt_s, tr_s))

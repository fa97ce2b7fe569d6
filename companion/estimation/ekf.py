"""Extended Kalman filter, functional core.

State (``companion.estimation.state``): world NED position and velocity, roll, pitch, yaw, and the
horizontal wind.

Prediction (paper Eqs. 4-5, original EKF_model_Parrot): the horizontal velocity is driven by the
*estimated* attitude through the point-mass model with the profile's friction constants, the friction
acting on the velocity through the air (v - w)::

    d v_xy / dt = G g Rz(yaw) [-sin(pitch), sin(roll)] - (k_lin + k_quad |v_xy - w|) (v_xy - w)

(G = ``tilt_accel_gain``). The original had no wind (w = 0): in a steady wind the tilt that holds the
vehicle against it then predicts an acceleration the velocity measurements keep correcting, which biases
the velocity estimate against the wind (issue 13: about 0.05 m/s per axis in 6 m/s). Here the wind is a
random walk (``wind_walk_m_s_per_sqrt_s``) observed through exactly that mismatch: the tilt the vehicle
needs to keep its measured velocity. On the ground (``grounded``: the vehicle reports it is landed, or its
estimated height is below ``ground_height_m``) the ground holds the vehicle, not the air: the friction then
acts on the ground velocity, and the wind is neither used nor observed. Vertical velocity and yaw are random walks, the yaw advancing with
the measured yaw rate when one is given. Roll and pitch are random walks or, with
``attitude_reversion_tau_s``, first-order processes relaxing to level between attitude measurements:
the original's identified attitude model with zero input, which makes a measurement gap predict a
level vehicle (friction-only deceleration) instead of extrapolating a biased tilt. Integration is explicit Euler in steps of at most
``predict_step_max_s``; the covariance uses the analytic Jacobian.

Update: innovations are gated with the squared Mahalanobis distance nu^T S^-1 nu against the
chi-square quantile of the profile's gate probability (the original computed nu^T S nu, and had
the gate effectively off). Non-finite or out-of-range measurements are rejected before that.

The covariance algebra is filterpy's (P = F P F^T + Q; the covariance update), written out here on
the 11x11 state because filterpy's general routines cost 3x more per call, and the EKF runs a few
hundred times per simulated second (tests/unit/test_ekf.py checks both against filterpy).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np
from companion.estimation.models.base import MeasurementModel, Rejection
from companion.estimation.state import D, DIM, E, N, PITCH, ROLL, VD, VE, VN, WE, WN, YAW
from companion.geometry import wrap_pi
from companion.units import GRAVITY_M_S2

_SPEED_EPS_M_S = 1e-6  # Jacobian guard at v = 0 (the original used the same epsilon)


@dataclass(frozen=True, slots=True, kw_only=True)
class ProcessModel:
    tilt_accel_gain: float
    drag_linear_per_s: float
    drag_quadratic_per_m: float
    accel_noise_m_s2: float
    vertical_accel_noise_m_s2: float
    attitude_rate_noise_rad_s: float
    yaw_rate_noise_rad_s: float
    attitude_reversion_tau_s: float | None = None
    step_max_s: float = 0.02
    wind_walk_m_s_per_sqrt_s: float = 0.0   # 0 with a zero initial wind variance: the original's model (w = 0)

    @classmethod
    def from_profile(cls, profile) -> "ProcessModel":
        e = profile.estimation
        return cls(tilt_accel_gain=e.tilt_accel_gain, drag_linear_per_s=e.drag_linear_per_s,
                   drag_quadratic_per_m=e.drag_quadratic_per_m, accel_noise_m_s2=e.accel_noise_m_s2,
                   vertical_accel_noise_m_s2=e.vertical_accel_noise_m_s2,
                   attitude_rate_noise_rad_s=e.attitude_rate_noise_rad_s, yaw_rate_noise_rad_s=e.yaw_rate_noise_rad_s,
                   attitude_reversion_tau_s=e.attitude_reversion_tau_s, step_max_s=e.predict_step_max_s,
                   wind_walk_m_s_per_sqrt_s=e.wind_walk_m_s_per_sqrt_s)


@dataclass(frozen=True, slots=True)
class UpdateResult:
    x: np.ndarray
    P: np.ndarray
    rejection: Rejection | None
    mahalanobis_sq: float


@functools.lru_cache(maxsize=64)
def chi2_threshold(probability: float, dof: int) -> float:
    """Chi-square quantile for 1 or 2 degrees of freedom (closed forms; no SciPy needed; cached)."""
    if dof == 1:
        z = NormalDist().inv_cdf(0.5 + probability / 2.0)
        return z * z
    if dof == 2:
        return -2.0 * math.log(1.0 - probability)
    raise ValueError(f"no closed-form chi-square quantile for {dof} degrees of freedom")


def horizontal_acceleration(x: np.ndarray, model: ProcessModel, grounded: bool = False) -> np.ndarray:
    """World (north, east) acceleration of the point-mass model at state x (``grounded``: no wind acts)."""
    g = model.tilt_accel_gain * GRAVITY_M_S2
    forward, right = -g * math.sin(x[PITCH]), g * math.sin(x[ROLL])
    c, s = math.cos(x[YAW]), math.sin(x[YAW])
    an, ae = (x[VN], x[VE]) if grounded else (x[VN] - x[WN], x[VE] - x[WE])   # through the air
    k = model.drag_linear_per_s + model.drag_quadratic_per_m * math.hypot(an, ae)
    return np.array([c * forward - s * right - k * an, s * forward + c * right - k * ae])


def transition_jacobian(x: np.ndarray, model: ProcessModel, dt_s: float, grounded: bool = False) -> np.ndarray:
    """F = I + A dt, with A = d(x_dot)/dx of the continuous model."""
    a = np.zeros((DIM, DIM))
    a[N, VN] = a[E, VE] = a[D, VD] = 1.0
    g = model.tilt_accel_gain * GRAVITY_M_S2
    c, s = math.cos(x[YAW]), math.sin(x[YAW])
    forward, right = -g * math.sin(x[PITCH]), g * math.sin(x[ROLL])
    d_forward_d_pitch, d_right_d_roll = -g * math.cos(x[PITCH]), g * math.cos(x[ROLL])
    a[VN, PITCH], a[VE, PITCH] = c * d_forward_d_pitch, s * d_forward_d_pitch
    a[VN, ROLL], a[VE, ROLL] = -s * d_right_d_roll, c * d_right_d_roll
    a[VN, YAW], a[VE, YAW] = -s * forward - c * right, c * forward - s * right
    an, ae = (x[VN], x[VE]) if grounded else (x[VN] - x[WN], x[VE] - x[WE])   # through the air
    speed = max(math.hypot(an, ae), _SPEED_EPS_M_S)
    k = model.drag_linear_per_s + model.drag_quadratic_per_m * speed
    kq = model.drag_quadratic_per_m
    a[VN, VN] = -k - kq * an * an / speed
    a[VN, VE] = -kq * an * ae / speed
    a[VE, VN] = -kq * ae * an / speed
    a[VE, VE] = -k - kq * ae * ae / speed
    if not grounded:
        a[VN, WN], a[VN, WE], a[VE, WN], a[VE, WE] = -a[VN, VN], -a[VN, VE], -a[VE, VN], -a[VE, VE]
    F = np.eye(DIM) + a * dt_s
    if model.attitude_reversion_tau_s is not None:  # exact, as in predict()
        F[ROLL, ROLL] = F[PITCH, PITCH] = math.exp(-dt_s / model.attitude_reversion_tau_s)
    return F


@functools.lru_cache(maxsize=256)
def process_noise(model: ProcessModel, dt_s: float) -> np.ndarray:
    """Discrete white-noise acceleration for position/velocity, random-walk noise for the angles (a function of
    the model and dt only: cached; do not modify the returned array)."""
    q = np.zeros((DIM, DIM))
    for pos, vel, sigma in ((N, VN, model.accel_noise_m_s2), (E, VE, model.accel_noise_m_s2),
                            (D, VD, model.vertical_accel_noise_m_s2)):
        var = sigma * sigma
        q[pos, pos] = var * dt_s ** 3 / 3.0
        q[pos, vel] = q[vel, pos] = var * dt_s ** 2 / 2.0
        q[vel, vel] = var * dt_s
    q[ROLL, ROLL] = q[PITCH, PITCH] = model.attitude_rate_noise_rad_s ** 2 * dt_s
    q[YAW, YAW] = model.yaw_rate_noise_rad_s ** 2 * dt_s
    q[WN, WN] = q[WE, WE] = model.wind_walk_m_s_per_sqrt_s ** 2 * dt_s
    return q


def predict(x: np.ndarray, P: np.ndarray, dt_s: float, model: ProcessModel,
            yaw_rate_rad_s: float | None = None, grounded: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Propagate (x, P) by ``dt_s`` seconds; returns new arrays (inputs are not modified)."""
    if dt_s <= 0.0:
        return x, P
    steps = max(1, math.ceil(dt_s / model.step_max_s - 1e-9))
    h = dt_s / steps
    x = np.array(x, dtype=float)
    Q = process_noise(model, h)
    for _ in range(steps):
        F = transition_jacobian(x, model, h, grounded)
        P = F @ P @ F.T + Q
        accel = horizontal_acceleration(x, model, grounded)
        x = x.copy()
        x[N:D + 1] += x[VN:VD + 1] * h
        x[VN:VE + 1] += accel * h
        if model.attitude_reversion_tau_s is not None:
            decay = math.exp(-h / model.attitude_reversion_tau_s)
            x[ROLL] *= decay
            x[PITCH] *= decay
        if yaw_rate_rad_s is not None:
            x[YAW] += yaw_rate_rad_s * h
        x[YAW] = wrap_pi(x[YAW])
    return x, 0.5 * (P + P.T)


def _inverse(S: np.ndarray) -> np.ndarray:
    """The inverse of a small symmetric innovation covariance (closed forms for 1 and 2 dimensions, the
    measurements here; numpy's general inverse costs more than the rest of the update)."""
    if S.shape == (1, 1):
        return np.array([[1.0 / S[0, 0]]])
    if S.shape == (2, 2):
        a, b, c, d = S[0, 0], S[0, 1], S[1, 0], S[1, 1]
        det = a * d - b * c
        return np.array([[d, -b], [-c, a]]) / det
    return np.linalg.inv(S)


def update(x: np.ndarray, P: np.ndarray, model: MeasurementModel, z: np.ndarray, R: np.ndarray,
           gate_chi2: float | None) -> UpdateResult:
    """Fuse one measurement, or reject it (state unchanged) with the reason."""
    z = np.asarray(z, dtype=float)
    rejection = model.check(z)
    if rejection is not None:
        return UpdateResult(x, P, rejection, math.nan)
    nu = model.residual(z, model.h(x))
    selects = getattr(model, "selects", None)
    if selects is not None:
        # H picks state components (times a sign): P H^T and H P H^T are those columns and rows of P, exactly the
        # products with the 0/1 matrix, without building H or multiplying by it
        columns, sign = selects
        PHt = P[:, columns] if sign > 0 else -P[:, columns]
        HPHt = PHt[columns, :] if sign > 0 else -PHt[columns, :]
    else:
        H = model.jacobian(x)
        PHt = P @ H.T
        HPHt = H @ PHt
    S_inv = _inverse(HPHt + R)
    mahalanobis_sq = float(nu @ S_inv @ nu)
    if gate_chi2 is not None and mahalanobis_sq > gate_chi2:
        return UpdateResult(x, P, Rejection.GATED, mahalanobis_sq)
    # The (wrapped, nonlinear) EKF innovation nu. With the optimal gain the Joseph form filterpy uses,
    # (I - KH) P (I - KH)^T + K R K^T, equals P - K H P (tests/unit/test_ekf.py checks it against filterpy);
    # this costs half as much, and the result is symmetrised.
    K = PHt @ S_inv
    x_new = x + K @ nu
    x_new[YAW] = wrap_pi(float(x_new[YAW]))
    P_new = P - K @ PHt.T
    return UpdateResult(x_new, 0.5 * (P_new + P_new.T), None, mahalanobis_sq)

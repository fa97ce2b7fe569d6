"""Camera geometry for a down-facing camera over flat ground. Pure (numpy + OpenCV point maths).

Frames: camera x = image right, y = image down, z = optical axis. Mounted looking down with the image
top towards the nose (``mount_yaw = 0``): camera x = body right, camera y = body backward,
camera z = body down. The *heading frame* is level and turns with the vehicle's yaw: forward, right,
down; it is the frame of the EKF's body-velocity measurement.

A ground point seen along unit-z bearings b0 (at t0) and b1 (at t1), both expressed in the heading
frame of t0, lies at distance h / b_z below the camera, so the camera's displacement is
``h0 b0 / b0_z - h1 b1 / b1_z`` (exact for flat ground; rotation over the interval, from the gyro,
enters through b1: that is the derotation).
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

# columns: the camera's axes in body FRD coordinates (image right = body right, image down = body back)
CAMERA_TO_BODY_LEVEL_MOUNT = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def camera_to_body(mount_yaw_rad: float) -> np.ndarray:
    c, s = math.cos(mount_yaw_rad), math.sin(mount_yaw_rad)
    return CAMERA_TO_BODY_LEVEL_MOUNT @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def camera_matrix(camera) -> np.ndarray:
    cx, cy = camera.principal_point_px
    return np.array([[camera.fx_px, 0.0, cx], [0.0, camera.fy_px, cy], [0.0, 0.0, 1.0]])


ASPECT_TOLERANCE = 0.01   # relative: 640x480 against 320x240 matches, 640x360 does not


def scaled_camera(camera, width_px: int, height_px: int):
    """The camera's intrinsics for frames of another size with the same aspect ratio (the sensor binned or the
    stream scaled): focal lengths and principal point scaled about pixel centres, distortion unchanged (it acts on
    normalised coordinates). None when the aspect ratio differs: the calibration cannot apply."""
    sx, sy = width_px / camera.width_px, height_px / camera.height_px
    if abs(sx - sy) > ASPECT_TOLERANCE * max(sx, sy):
        return None
    cx, cy = camera.principal_point_px
    return dataclasses.replace(camera, width_px=width_px, height_px=height_px, fx_px=camera.fx_px * sx,
                               fy_px=camera.fy_px * sy, cx_px=(cx + 0.5) * sx - 0.5, cy_px=(cy + 0.5) * sy - 0.5)


def normalized_points(points_px: np.ndarray, camera) -> np.ndarray:
    """Pixel coordinates (N, 2) -> undistorted normalised image coordinates (N, 2)."""
    if len(points_px) == 0:
        return np.zeros((0, 2))
    pts = np.asarray(points_px, dtype=np.float64).reshape(-1, 1, 2)
    return cv2.undistortPoints(pts, camera_matrix(camera), np.asarray(camera.distortion, dtype=np.float64)).reshape(-1, 2)


def level_rotation(roll_rad: float, pitch_rad: float) -> np.ndarray:
    """Body FRD -> heading frame (level, yaw removed): R = Ry(pitch) Rx(roll)."""
    cr, sr, cp, sp = math.cos(roll_rad), math.sin(roll_rad), math.cos(pitch_rad), math.sin(pitch_rad)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    return ry @ rx


def rotation_from_rates(rates_rad_s, dt_s: float) -> np.ndarray:
    """Body rotation over ``dt_s`` at constant body rates (Rodrigues): R_b0_b1, so v_b0 = R @ v_b1."""
    w = np.asarray(rates_rad_s, dtype=float) * dt_s
    angle = float(np.linalg.norm(w))
    if angle < 1e-12:
        return np.eye(3)
    k = w / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * (kx @ kx)


def ground_displacements(n0: np.ndarray, n1: np.ndarray, roll0_rad: float, pitch0_rad: float,
                         rates_rad_s, dt_s: float, height0_m: float, height1_m: float,
                         mount_yaw_rad: float = 0.0) -> np.ndarray:
    """The camera's displacement (N, 3) in the heading frame of t0, one estimate per tracked point.

    ``n0``, ``n1``: normalised coordinates of the same ground points at t0 and t1; ``rates_rad_s``:
    the mean body rates over the interval (gyro); heights: above the ground at t0 and t1.
    """
    r_cb = camera_to_body(mount_yaw_rad)
    r0 = level_rotation(roll0_rad, pitch0_rad) @ r_cb
    r1 = level_rotation(roll0_rad, pitch0_rad) @ rotation_from_rates(rates_rad_s, dt_s) @ r_cb
    ones = np.ones((len(n0), 1))
    b0 = np.hstack([n0, ones]) @ r0.T
    b1 = np.hstack([n1, ones]) @ r1.T
    valid = (b0[:, 2] > 0.05) & (b1[:, 2] > 0.05)  # rays that reach the ground ahead of the camera
    d = np.full((len(n0), 3), np.nan)
    d[valid] = height0_m * b0[valid] / b0[valid, 2:3] - height1_m * b1[valid] / b1[valid, 2:3]
    return d


def pixel_speed_limit_m_s(max_flow_px: float, focal_px: float, height_m: float, rate_hz: float) -> float:
    """The fastest ground speed whose image motion stays within ``max_flow_px`` per frame (level flight)."""
    return max_flow_px * height_m * rate_hz / focal_px

"""Vehicle profiles shipped with companion (``ardrone2``, ``ardrone1``, ``pelican``, ``sitl-quad``) and their loader."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from companion.config import ConfigError, Problem, from_mapping, load_yaml_file
from companion.config.yamlio import resolve_named_file, shipped_names
from profiles.schema import Profile

PROFILE_DIR = Path(__file__).resolve().parent


def shipped_profiles() -> list[str]:
    """Names of the profiles shipped with the package."""
    return shipped_names(PROFILE_DIR)


def resolve_profile_path(name_or_path: str | Path) -> Path:
    """A shipped profile name (``ardrone2``) or a path to a YAML file."""
    return resolve_named_file(name_or_path, PROFILE_DIR, "profile")


def load_profile(name_or_path: str | Path) -> Profile:
    """Load and validate a profile; raises ConfigError naming the file, key and line of every problem.

    A ``camera.calibration_file`` is read here and its intrinsics replace the profile's.
    """
    path = resolve_profile_path(name_or_path)
    data, lines = load_yaml_file(path)
    profile = from_mapping(Profile, data, str(path), lines)
    if profile.camera.calibration_file:
        calibration = Path(profile.camera.calibration_file)
        if not calibration.is_absolute():
            calibration = path.parent / calibration
        camera = apply_calibration(profile.camera, calibration, f"{path}:{lines.get('camera.calibration_file', '?')}")
        profile = dataclasses.replace(profile, camera=camera)
    return profile


def _ros_camera_info(path: Path):
    """(K, distortion, width, height) from a ROS ``camera_info`` YAML file (camera_calibration's output:
    ``camera_matrix: {rows: 3, cols: 3, data: [...]}``, ``distortion_model: plumb_bob``), or None when the
    file is not one (an OpenCV FileStorage file starts with ``%YAML:1.0`` and is left to OpenCV)."""
    import numpy as np

    head = path.read_bytes()[:64]
    if head.lstrip().startswith(b"%YAML:1") or head.lstrip().startswith(b"<?xml"):
        return None
    try:
        data, _ = load_yaml_file(path)
    except ConfigError:
        return None
    matrix = data.get("camera_matrix") if isinstance(data, dict) else None
    if not (isinstance(matrix, dict) and "data" in matrix):
        return None
    model = data.get("distortion_model", "plumb_bob")
    if model not in ("plumb_bob", "rational_polynomial"):
        raise ConfigError(str(path), [Problem("distortion_model", f"{model!r}: only plumb_bob (k1, k2, p1, p2, k3) "
                                                                  "is supported")])
    try:
        k = np.array(matrix["data"], dtype=float).reshape(3, 3)
        coefficients = data.get("distortion_coefficients") or {}
        dist = np.array(coefficients.get("data", []) if isinstance(coefficients, dict) else [], dtype=float)
        width, height = float(data.get("image_width", 0)), float(data.get("image_height", 0))
    except (TypeError, ValueError):
        raise ConfigError(str(path), [Problem("camera_matrix", "expected 9 numbers in camera_matrix.data and "
                                                               "numbers in distortion_coefficients.data")]) from None
    if model == "rational_polynomial" and np.any(dist[5:] != 0.0):
        raise ConfigError(str(path), [Problem("distortion_coefficients", "rational_polynomial with k4-k6 set: only "
                                                                         "plumb_bob is supported")])
    return k, dist, width, height


def apply_calibration(camera, path: Path, where: str):
    """Intrinsics from a calibration file: OpenCV's (cv2.FileStorage YAML or XML: camera_matrix 3x3,
    distortion_coefficients with 4, 5 or more values, image_width, image_height) or ROS's camera_info YAML."""
    import cv2
    import numpy as np

    def fail(message):
        raise ConfigError(str(path), [Problem("", f"{message} (calibration_file at {where})")])

    if not path.is_file():
        fail("no such calibration file")
    ros = _ros_camera_info(path)
    if ros is not None:
        k, dist, width, height = ros
    else:
        storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        try:
            if not storage.isOpened():
                fail("not an OpenCV calibration file nor a ROS camera_info file")
            k = storage.getNode("camera_matrix").mat()
            dist = storage.getNode("distortion_coefficients").mat()
            width, height = storage.getNode("image_width").real(), storage.getNode("image_height").real()
        finally:
            storage.release()
    if k is None or k.shape != (3, 3) or not np.all(np.isfinite(k)) or k[0, 0] <= 0 or k[1, 1] <= 0:
        fail("camera_matrix must be a finite 3x3 matrix with positive focal lengths")
    coefficients = [] if dist is None else [float(v) for v in dist.ravel()]
    if len(coefficients) < 4 or not all(math.isfinite(v) for v in coefficients):
        fail("distortion_coefficients must hold at least k1, k2, p1, p2")
    coefficients = (coefficients + [0.0])[:5]
    if not (width > 0 and height > 0):
        fail("image_width and image_height are required")
    return dataclasses.replace(camera, width_px=int(width), height_px=int(height), fx_px=float(k[0, 0]),
                               fy_px=float(k[1, 1]), cx_px=float(k[0, 2]), cy_px=float(k[1, 2]),
                               distortion=tuple(coefficients))


__all__ = ["Profile", "load_profile", "shipped_profiles", "resolve_profile_path", "PROFILE_DIR"]

import math
import textwrap
from pathlib import Path

import pytest

from companion.config import ConfigError
from profiles import load_profile, shipped_profiles

ALL = ["ardrone1", "ardrone2", "pelican", "sitl-quad"]


def test_every_shipped_profile_loads():
    assert shipped_profiles() == sorted(ALL)
    for name in ALL:
        profile = load_profile(name)
        env = profile.envelope
        assert env.v_at_max_m_s + env.v_ct_max_m_s <= env.v_xy_max_m_s + 1e-9


def test_ardrone2_has_the_papers_section5_values():
    env = load_profile("ardrone2").envelope
    assert (env.v_xy_max_m_s, env.v_at_max_m_s, env.v_ct_max_m_s) == (2.75, 2.0, 0.75)
    assert (env.r_conf_m, env.v_stall_turn_m_s, env.t_rv_max_s, env.a_xy_max_m_s2) == (0.25, 0.25, 1.20, 0.70)
    assert env.a_turn_m_s2 == env.a_xy_max_m_s2  # a_turn_max defaults to a_xy_max


def test_degrees_in_files_become_radians():
    profile = load_profile("ardrone2")
    assert profile.control.max_tilt_rad == pytest.approx(math.radians(15.0))
    assert profile.planner.turn_alpha_min_rad == pytest.approx(math.radians(75.0))


def write(tmp_path, text, name="p.yaml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


BASE = (load_profile.__globals__["PROFILE_DIR"] / "ardrone2.yaml").read_text()


def variant(tmp_path, old, new):
    assert old in BASE
    return write(tmp_path, BASE.replace(old, new, 1))


def test_out_of_range_names_file_key_and_line(tmp_path):
    path = variant(tmp_path, "a_xy_max_m_s2: 0.70", "a_xy_max_m_s2: -1")
    with pytest.raises(ConfigError) as err:
        load_profile(path)
    line = BASE.splitlines().index("  a_xy_max_m_s2: 0.70") + 1
    assert f"{path}:{line}: envelope.a_xy_max_m_s2: must be > 0.0" in str(err.value)


def test_unknown_key_is_rejected_with_a_suggestion(tmp_path):
    path = variant(tmp_path, "r_conf_m: 0.25", "r_conf: 0.25")
    with pytest.raises(ConfigError, match=r"envelope.r_conf: unknown key; did you mean 'r_conf_m'"):
        load_profile(path)


def test_cross_field_rule_at_vs_ct(tmp_path):
    path = variant(tmp_path, "v_ct_max_m_s: 0.75", "v_ct_max_m_s: 1.0")
    with pytest.raises(ConfigError, match=r"envelope.v_at_max_m_s: v_at_max_m_s \+ v_ct_max_m_s = 3 exceeds v_xy_max_m_s"):
        load_profile(path)


def test_acceleration_beyond_the_tilt_limit_is_rejected(tmp_path):
    path = variant(tmp_path, "max_tilt_deg: 15", "max_tilt_deg: 2")
    with pytest.raises(ConfigError, match=r"envelope.a_xy_max_m_s2: 0.7 m/s\^2 is more than the tilt limit allows"):
        load_profile(path)


def test_an_acceleration_lead_for_a_reference_model_that_is_off_is_rejected(tmp_path):
    path = variant(tmp_path, "speed_reference_tr_s: 0.90", "speed_reference_tr_s: null")
    with pytest.raises(ConfigError, match=r"planner.acceleration_lead: reference needs control.speed_reference_tr_s"):
        load_profile(path)


def test_wrong_type_missing_key_duplicate_and_syntax(tmp_path):
    with pytest.raises(ConfigError, match="envelope.r_conf_m: expected a number, got 'wide'"):
        load_profile(variant(tmp_path, "r_conf_m: 0.25", "r_conf_m: wide"))
    with pytest.raises(ConfigError, match="envelope.v_xy_max_m_s: missing required key"):
        load_profile(variant(tmp_path, "  v_xy_max_m_s: 2.75\n", ""))
    with pytest.raises(ConfigError, match="envelope.r_conf_m: duplicate key"):
        load_profile(variant(tmp_path, "r_conf_m: 0.25", "r_conf_m: 0.25\n  r_conf_m: 0.3"))
    with pytest.raises(ConfigError, match=r"p.yaml:3: not valid YAML"):
        load_profile(write(tmp_path, "a: 1\nb: [1, 2\nc: 3\n"))
    with pytest.raises(ConfigError, match="no such profile"):
        load_profile("no-such-vehicle")


def test_every_problem_is_reported_at_once(tmp_path):
    text = BASE.replace("r_conf_m: 0.25", "r_conf_m: -3").replace("rate_hz: 30", "rate_hz: 1")
    with pytest.raises(ConfigError) as err:
        load_profile(write(tmp_path, text))
    assert len(err.value.problems) == 2


def test_non_finite_numbers_are_rejected(tmp_path):
    with pytest.raises(ConfigError, match="must be finite"):
        load_profile(variant(tmp_path, "r_conf_m: 0.25", "r_conf_m: .nan"))


def test_opencv_calibration_file_replaces_the_intrinsics(tmp_path):
    import cv2
    import numpy as np

    from companion.config import ConfigError

    calibration = tmp_path / "bottom_camera.yaml"
    storage = cv2.FileStorage(str(calibration), cv2.FILE_STORAGE_WRITE)
    storage.write("image_width", 640)
    storage.write("image_height", 480)
    storage.write("camera_matrix", np.array([[500.0, 0.0, 321.5], [0.0, 505.0, 239.0], [0.0, 0.0, 1.0]]))
    storage.write("distortion_coefficients", np.array([[-0.1, 0.02, 0.001, -0.002]]))
    storage.release()
    base = Path(load_profile.__globals__["PROFILE_DIR"]) / "sitl-quad.yaml"
    text = base.read_text() + "camera:\n  calibration_file: bottom_camera.yaml\n"
    profile_path = tmp_path / "quad.yaml"
    profile_path.write_text(text)
    camera = load_profile(profile_path).camera
    assert (camera.width_px, camera.height_px, camera.fx_px, camera.fy_px) == (640, 480, 500.0, 505.0)
    assert camera.principal_point_px == (321.5, 239.0)
    assert camera.distortion == (-0.1, 0.02, 0.001, -0.002, 0.0)
    (tmp_path / "bottom_camera.yaml").write_text("%YAML:1.0\n---\nimage_width: 640\n")
    with pytest.raises(ConfigError, match="camera_matrix must be"):
        load_profile(profile_path)


def test_a_failsafe_response_outside_its_choices_is_refused_with_them(tmp_path):
    path = write(tmp_path, BASE + "integrity:\n  on_battery_low: hold\n")
    with pytest.raises(ConfigError, match=r"integrity.on_battery_low: expected one of return, land, slow; got 'hold'"):
        load_profile(path)
    assert load_profile(write(tmp_path, BASE + "integrity:\n  on_estimate_untrusted: hold\n")).integrity.on_estimate_untrusted.value == "hold"

"""Frames with their capture times, intrinsics for other frame sizes, and ``companion flow`` (the flow offline).

Sequences are rendered by the SITL's camera (sitl/camera.py) under known motion, written to disk as a user's
recording would be, and read back through the same code a flight or a replay uses.
"""

import asyncio
import csv
import dataclasses
import json
import math

import cv2
import numpy as np
import pytest

from companion.flow.frames import FrameError, FrameRecorder, ImageSequence, VideoFile, natural_key
from companion.flow.geometry import scaled_camera
from companion.flow.replay import LoggedMotion, MotionTrack, ReplayError, Truth, replay, statistics
from companion.flow.velocity import FlowEstimator, FrameMotion, FrameSizeError
from profiles import load_profile
from sitl.camera import GroundCamera
from tests.conftest import companion_run
from tests.datafiles import data_file

PROFILE = load_profile("ardrone2")      # 320x240, 30 fps
DT = 1.0 / PROFILE.camera.rate_hz
HEIGHT_M = 3.0
SPEED_M_S = 1.0
RMS_LIMIT_M_S = 0.05                    # issue 4: velocity error RMS <= 0.05 m/s inside the envelope


def render(n, camera=PROFILE.camera, start=0):
    renderer = GroundCamera(camera, "gravel", seed=2, noise_std=2.0)
    return [renderer.render(np.array([SPEED_M_S * k * DT, 0.0, -HEIGHT_M]), 0.0, 0.0, 0.0) for k in range(start, start + n)]


def rms_forward(samples):
    return float(np.sqrt(np.mean([(s.forward_m_s - SPEED_M_S) ** 2 + s.right_m_s ** 2 for s in samples])))


# ---- capture times -------------------------------------------------------------------------------------

def test_file_names_sort_by_their_numbers():
    names = ["frame10.png", "frame2.png", "frame1.png", "Frame11.png", "frame0.png"]
    assert sorted(names, key=natural_key) == ["frame0.png", "frame1.png", "frame2.png", "frame10.png", "Frame11.png"]


def test_unpadded_names_play_in_number_order_at_the_stated_rate(tmp_path):
    for k in range(12):
        (tmp_path / f"{k}.png").write_bytes(b"")
    sequence = ImageSequence(tmp_path, rate_hz=20.0)
    assert [p.name for p in sequence.files] == [f"{k}.png" for k in range(12)]
    assert sequence.times_s == pytest.approx([k / 20.0 for k in range(12)])
    assert "20 Hz" in sequence.origin


@pytest.mark.parametrize("names, times, origin", [
    (["1403636579763555584", "1403636579813555456", "1403636579863555584"],
     [1403636579.763555584, 1403636579.813555456, 1403636579.863555584], "nanoseconds"),   # EuRoC
    (["1305031102.175304", "1305031102.211214", "1305031102.243211"],
     [1305031102.175304, 1305031102.211214, 1305031102.243211], "seconds"),                 # TUM RGB-D
])
def test_capture_times_from_the_file_names(tmp_path, names, times, origin):
    for name in reversed(names):
        (tmp_path / f"{name}.png").write_bytes(b"")
    sequence = ImageSequence(tmp_path)
    assert [p.stem for p in sequence.files] == names
    assert sequence.times_s == pytest.approx(times, abs=1e-6) and origin in sequence.origin


def test_capture_times_from_a_timestamps_file_and_from_euroc_data_csv(tmp_path):
    own = tmp_path / "own"
    own.mkdir()
    for name in ("a.png", "b.png", "c.png"):
        (own / name).write_bytes(b"")
    (own / "timestamps.csv").write_text("file,t_s,note\nb.png,10.0,x\n# a comment\na.png,10.05,y\nc.png,10.2,z\n")
    sequence = ImageSequence(own, rate_hz=30.0)   # the file wins over the rate
    assert [p.name for p in sequence.files] == ["b.png", "a.png", "c.png"] and sequence.times_s == [10.0, 10.05, 10.2]
    data = tmp_path / "cam0" / "data"
    data.mkdir(parents=True)
    for name in ("x.png", "y.png"):
        (data / name).write_bytes(b"")
    (tmp_path / "cam0" / "data.csv").write_text("#timestamp [ns],filename\n1000000000,x.png\n1033000000,y.png\n")
    assert ImageSequence(data).times_s == pytest.approx([1.0, 1.033])


@pytest.mark.parametrize("content, message", [
    ("name,time\na.png,1\n", r"timestamps.csv:1: the header must name the columns 'file' and 't_s'"),
    ("file,t_s\na.png,1.0\nb.png,0.5\n", r"timestamps.csv:3: capture time 0.500000 s is not after"),
    ("file,t_s\na.png,one\n", r"timestamps.csv:2: expected file,t_s values"),
    ("file,t_s\na.png,1.0\nmissing.png,2.0\n", r"timestamps.csv:3: no image file 'missing.png'"),
    ("file,t_s\na.png,nan\n", r"timestamps.csv:2: capture time 'nan' is not a number"),
])
def test_a_bad_timestamps_file_is_refused_naming_the_line(tmp_path, content, message):
    for name in ("a.png", "b.png"):
        (tmp_path / name).write_bytes(b"")
    (tmp_path / "timestamps.csv").write_text(content)
    with pytest.raises(FrameError, match=message):
        ImageSequence(tmp_path)


def test_no_images_or_no_times_is_a_clear_error(tmp_path):
    with pytest.raises(FrameError, match="no image files"):
        ImageSequence(tmp_path, rate_hz=30.0)
    (tmp_path / "a.png").write_bytes(b"")
    with pytest.raises(FrameError, match="no timestamps.csv and no times in the file names; give a rate"):
        ImageSequence(tmp_path)


def test_a_directory_camera_delivers_each_frame_at_its_capture_time_and_a_gap_is_measured_over_it(tmp_path):
    """``--camera dir:``: stamps are the recording's capture times (relative to the first), not the time a file was
    read; a dropped frame is a real gap of two periods, and the velocity over it is still right."""
    from companion.clock import SimClock
    from companion.flow.frames import DirectorySource

    images = render(14)
    times = []
    with open(tmp_path / "timestamps.csv", "w") as f:
        f.write("file,t_s\n")
        for k, image in enumerate(images):
            if k == 7:
                continue   # a dropped frame
            cv2.imwrite(str(tmp_path / f"f{k}.png"), image)
            f.write(f"f{k}.png,{100.0 + k * DT:.6f}\n")
            times.append(k * DT)

    async def collect():
        clock = SimClock()
        source = DirectorySource(tmp_path, clock, rate_hz=5.0)   # the rate is not used: the file has the times
        stamps, samples, estimator = [], [], FlowEstimator(PROFILE.camera, PROFILE.flow)
        start = clock.now_s()

        async def drive():
            while True:
                await clock.advance_to(clock.now_s() + 0.001)
                await asyncio.sleep(0)

        driver = asyncio.create_task(drive())
        async for frame in source.frames():
            stamps.append(frame.vehicle_time_s - start)
            sample = estimator.process(frame.image, frame.vehicle_time_s,
                                       FrameMotion(0.0, 0.0, (0.0, 0.0, 0.0), HEIGHT_M, HEIGHT_M))
            if sample is not None:
                samples.append(sample)
        driver.cancel()
        return stamps, samples

    stamps, samples = asyncio.run(collect())
    assert stamps == pytest.approx(times, abs=1e-6)   # the file holds microseconds
    assert len(samples) == 12 and rms_forward(samples) <= RMS_LIMIT_M_S   # the 2-period gap included


def test_a_video_file_gives_its_container_timestamps(tmp_path):
    path = tmp_path / "bottom.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (64, 48), False)
    for k in range(6):
        writer.write(np.full((48, 64), 40 * k, np.uint8))
    writer.release()
    frames = list(VideoFile(path, rate_hz=30.0))   # a recording at 25 fps with a 30 fps profile: its own times
    assert [f.vehicle_time_s for f in frames] == pytest.approx([k * 0.04 for k in range(6)])


# ---- intrinsics for other frame sizes -------------------------------------------------------------------

def test_intrinsics_scale_to_frames_of_the_same_aspect_ratio_and_refuse_another():
    cam = dataclasses.replace(PROFILE.camera, cx_px=160.0, cy_px=118.0)
    double = scaled_camera(cam, 640, 480)
    assert (double.fx_px, double.fy_px) == (2 * cam.fx_px, 2 * cam.fy_px)
    assert double.principal_point_px == (320.5, 236.5)     # about pixel centres: (c + 0.5) * 2 - 0.5
    centred = scaled_camera(PROFILE.camera, 160, 120)
    assert centred.principal_point_px == (79.5, 59.5)       # the image centre stays the image centre
    assert scaled_camera(cam, 640, 360) is None


def test_frames_twice_the_calibrations_size_measure_the_true_velocity_not_twice_it():
    # Before: 640x480 frames with a 320x240 calibration read 2x the velocity at quality 0.98 (issue 14).
    big = dataclasses.replace(PROFILE.camera, width_px=640, height_px=480, fx_px=2 * PROFILE.camera.fx_px,
                              fy_px=2 * PROFILE.camera.fy_px)
    estimator = FlowEstimator(PROFILE.camera, PROFILE.flow)
    samples = [s for k, image in enumerate(render(20, big))
               if (s := estimator.process(image, k * DT, FrameMotion(0.0, 0.0, (0.0, 0.0, 0.0), HEIGHT_M, HEIGHT_M)))]
    assert estimator.resized == 1 and len(samples) == 19
    assert rms_forward(samples) <= RMS_LIMIT_M_S
    with pytest.raises(FrameSizeError, match="640x360 pixels, the calibration is 320x240"):
        estimator.process(np.zeros((360, 640), np.uint8), 1.0, FrameMotion(0.0, 0.0, (0.0, 0.0, 0.0), 3.0, 3.0))


def test_a_ros_camera_info_file_is_a_calibration(tmp_path):
    from companion.config import ConfigError
    from profiles import PROFILE_DIR

    (tmp_path / "bottom.yaml").write_text(
        "image_width: 640\nimage_height: 480\ncamera_name: bottom\n"
        "camera_matrix:\n  rows: 3\n  cols: 3\n  data: [500.0, 0.0, 321.5, 0.0, 505.0, 239.0, 0.0, 0.0, 1.0]\n"
        "distortion_model: plumb_bob\n"
        "distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [-0.1, 0.02, 0.001, -0.002, 0.003]\n"
        "rectification_matrix:\n  rows: 3\n  cols: 3\n  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]\n")
    profile_path = tmp_path / "quad.yaml"
    profile_path.write_text((PROFILE_DIR / "sitl-quad.yaml").read_text() + "camera:\n  calibration_file: bottom.yaml\n")
    camera = load_profile(profile_path).camera
    assert (camera.width_px, camera.height_px, camera.fx_px, camera.fy_px) == (640, 480, 500.0, 505.0)
    assert camera.principal_point_px == (321.5, 239.0) and camera.distortion == (-0.1, 0.02, 0.001, -0.002, 0.003)
    (tmp_path / "bottom.yaml").write_text("camera_matrix: {rows: 3, cols: 3, data: [1, 2]}\n")
    with pytest.raises(ConfigError, match="expected 9 numbers in camera_matrix.data"):
        load_profile(profile_path)
    (tmp_path / "bottom.yaml").write_text("camera_matrix: {rows: 3, cols: 3, data: [1, 0, 0, 0, 1, 0, 0, 0, 1]}\n"
                                          "distortion_model: equidistant\n")
    with pytest.raises(ConfigError, match="only plumb_bob"):
        load_profile(profile_path)


# ---- motion, replay ------------------------------------------------------------------------------------

def test_motion_track_gives_the_attitude_at_capture_and_the_exact_mean_rate_over_an_interval():
    t = np.linspace(0.0, 1.0, 11)                       # 10 Hz samples of a rate ramping 0 -> 1 rad/s
    track = MotionTrack(t, 0.1 * t, -0.2 * t, t, 2 * t, -t, 3.0 + t, source="test")
    m = track.motion(0.23, 0.57)
    assert m.roll_rad == pytest.approx(0.023) and m.pitch_rad == pytest.approx(-0.046)
    assert m.rates_rad_s == pytest.approx(((0.23 + 0.57) / 2, 0.23 + 0.57, -(0.23 + 0.57) / 2))   # mean of a ramp
    assert (m.height0_m, m.height1_m) == pytest.approx((3.23, 3.57))
    first = track.motion(None, 0.5)
    assert first.rates_rad_s == (0.0, 0.0, 0.0) and first.height0_m == first.height1_m == pytest.approx(3.5)
    assert track.motion(0.9, 1.2) is None                  # outside the recording: no guess
    with pytest.raises(ReplayError, match="same time"):
        MotionTrack([0.0, 0.0], [0, 0], [0, 0], [0, 0], [0, 0], [0, 0], [1, 1], source="dup")


def test_a_motion_csv_with_a_bad_cell_is_refused_naming_the_line_and_column(tmp_path):
    path = tmp_path / "motion.csv"
    path.write_text("t_s,roll_rad,pitch_rad,p_rad_s,q_rad_s,r_rad_s,height_m\n0,0,0,0,0,0,1\n0.1,0,zero,0,0,0,1\n")
    with pytest.raises(ReplayError, match=r"motion.csv:3: pitch_rad: 'zero' is not a number"):
        MotionTrack.from_csv(path)
    path.write_text("t_s,roll_rad\n0,0\n")
    with pytest.raises(ReplayError, match=r"motion.csv:1: missing column\(s\) pitch_rad, p_rad_s"):
        MotionTrack.from_csv(path)


def _write_sequence(directory, images, t0=5.0, corrupt=(), resize=()):
    directory.mkdir(exist_ok=True)
    with open(directory / "timestamps.csv", "w") as f:
        f.write("file,t_s\n")
        for k, image in enumerate(images):
            name = f"{k:04d}.png"
            if k in corrupt:
                (directory / name).write_bytes(b"\x89PNG garbage")
            else:
                cv2.imwrite(str(directory / name), image[::2, ::2] if k in resize else image)
            f.write(f"{name},{t0 + k * DT:.6f}\n")


def test_replay_over_a_recorded_sequence_with_a_corrupt_frame_and_a_size_change(tmp_path):
    """The same estimator as in flight, over frames from disk: a corrupt file and frames at half size (the same
    aspect ratio: intrinsics scaled) restart the tracks, and the samples stay within the flow's accuracy."""
    _write_sequence(tmp_path / "frames", render(40), corrupt={10}, resize={20, 21, 22, 23, 24})
    t = np.arange(4.0, 7.0, 0.01)
    motion = MotionTrack(t, 0 * t, 0 * t, 0 * t, 0 * t, 0 * t, HEIGHT_M + 0 * t, source="constant")
    truth_path = tmp_path / "truth.csv"
    truth_path.write_text("t_s,forward_m_s,right_m_s\n4.0,1.0,0.0\n7.0,1.0,0.0\n")
    sequence = ImageSequence(tmp_path / "frames")
    result = replay(sequence, motion, PROFILE.camera, PROFILE.flow, Truth(truth_path))
    assert result.frames == 40 and result.rejected == 1
    by_frame = {r.frame: r for r in result.rows}
    assert by_frame[10].problem.startswith("unreadable") and by_frame[11].t_s is None   # tracks restarted after it
    assert by_frame[20].t_s is None and by_frame[21].t_s is not None                   # restarted at the new size
    assert result.samples == 40 - 1 - 4        # frame 0, the corrupt frame and the first after it, both size changes
    stats = statistics(result, PROFILE.flow.low_quality_norm)
    assert stats["error"]["n"] == result.samples and stats["error"]["rms_m_s"] <= RMS_LIMIT_M_S


def test_the_recorder_writes_what_the_sequence_reads_back(tmp_path):
    images = render(5)
    recorder = FrameRecorder(tmp_path / "frames")
    for k, image in enumerate(images):
        recorder.write(12.0 + k * DT, image, restarted=(k == 3))
    recorder.close()
    sequence = ImageSequence(tmp_path / "frames")
    assert sequence.times_s == pytest.approx([12.0 + k * DT for k in range(5)], abs=1e-6)
    assert sequence.restarted == {3}
    assert all(np.array_equal(sequence.load(k).image, images[k]) for k in range(5))   # lossless


def test_logged_motion_reads_a_flight_logs_flow_csv(tmp_path):
    from companion.logs import FlightLog
    from companion.messages import FlowSample

    log = FlightLog(tmp_path, {})
    sample = FlowSample(stamp_s=1.0, forward_m_s=0.5, right_m_s=-0.25, std_m_s=0.01, quality_norm=0.9, inliers=80,
                        features=100)
    log.flow_row(1.0, sample, 20.0333333, FrameMotion(0.0123456789, -0.02, (0.1, 0.2, -0.3), 2.5, 2.5012345))
    log.close()
    motion = LoggedMotion(tmp_path / "flow.csv")
    m = motion.motion(20.0, 20.03333)
    assert m.roll_rad == pytest.approx(0.0123457, abs=1e-7) and m.height1_m == pytest.approx(2.501235, abs=1e-6)
    assert motion.flight_sample(20.03333) == (0.5, -0.25, 0.9)
    assert motion.motion(20.0, 20.1) is None


def cli(*args, timeout=120):
    return companion_run(*args, capture_output=True, text=True, timeout=timeout)


def test_companion_flow_on_a_directory_with_a_motion_csv_and_truth(tmp_path):
    _write_sequence(tmp_path / "frames", render(30))
    with open(tmp_path / "motion.csv", "w") as f:
        f.write("t_s,roll_rad,pitch_rad,p_rad_s,q_rad_s,r_rad_s,height_m\n")
        for t in np.arange(4.9, 6.2, 0.01):
            f.write(f"{t:.3f},0,0,0,0,0,{HEIGHT_M}\n")
    (tmp_path / "truth.csv").write_text("t_s,forward_m_s,right_m_s\n4.0,1.0,0.0\n7.0,1.0,0.0\n")
    out = tmp_path / "out" / "replay.csv"
    out.parent.mkdir()
    proc = cli("flow", f"dir:{tmp_path / 'frames'}", "--motion", str(tmp_path / "motion.csv"), "--truth",
               str(tmp_path / "truth.csv"), "--profile", "ardrone2", "--out", str(out))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "29 samples from 30 frames" in proc.stdout and "error against truth" in proc.stdout
    with open(out) as f:
        rows = [r for r in csv.DictReader(f) if r["t_s"]]
    assert len(rows) == 29 and all(abs(float(r["forward_m_s"]) - 1.0) < 0.2 for r in rows)
    stats = json.loads(out.with_suffix(".json").read_text())
    assert stats["error"]["rms_m_s"] <= RMS_LIMIT_M_S and out.with_suffix(".png").stat().st_size > 10_000


def test_companion_flow_on_an_ardrone_video_capture(tmp_path):
    # pave:FILE: the bytes of an AR.Drone 2.0's TCP 5555 as they came: a real P-frame of a drone (before any key
    # frame: not decodable, left out), then H.264 in PaVE frames (PyAV's libx264), stamped 5.0 s on in ms
    from companion.flow.pave import PaveEncoder

    encoder = PaveEncoder(1.0 / DT)
    capture = data_file("ardrone/pave_first_frame_2696B.bin").read_bytes() + b"".join(
        encoder.encode(k, round((5.0 + k * DT) * 1000), image) for k, image in enumerate(render(30)))
    (tmp_path / "bottom.pave").write_bytes(capture)
    with open(tmp_path / "motion.csv", "w") as f:
        f.write("t_s,roll_rad,pitch_rad,p_rad_s,q_rad_s,r_rad_s,height_m\n")
        for t in np.arange(4.9, 6.2, 0.01):
            f.write(f"{t:.3f},0,0,0,0,0,{HEIGHT_M}\n")
    (tmp_path / "truth.csv").write_text("t_s,forward_m_s,right_m_s\n4.0,1.0,0.0\n7.0,1.0,0.0\n")
    out = tmp_path / "replay.csv"
    proc = cli("flow", f"pave:{tmp_path / 'bottom.pave'}", "--motion", str(tmp_path / "motion.csv"), "--truth",
               str(tmp_path / "truth.csv"), "--profile", "ardrone2", "--out", str(out), "--no-plot")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "30 PaVE frames from the first key frame, 1 before it" in proc.stdout, proc.stdout
    assert "29 samples from 30 frames" in proc.stdout, proc.stdout
    stats = json.loads(out.with_suffix(".json").read_text())
    # the same bound as the lossless images above: H.264 at the encoder's quality costs nothing measurable here,
    # and the millisecond time stamps at most 0.5 ms in 33 ms (1.5 % of 1 m/s)
    assert stats["error"]["rms_m_s"] <= RMS_LIMIT_M_S, stats
    only_p = tmp_path / "p.pave"
    only_p.write_bytes(data_file("ardrone/pave_first_frame_2696B.bin").read_bytes())
    refused = cli("flow", f"pave:{only_p}", "--motion", str(tmp_path / "motion.csv"))
    assert refused.returncode == 2 and "no key frame" in refused.stderr, refused.stderr
    (tmp_path / "not.pave").write_bytes(b"x" * 1000)
    refused = cli("flow", f"pave:{tmp_path / 'not.pave'}", "--motion", str(tmp_path / "motion.csv"))
    assert refused.returncode == 2 and "no PaVE frame" in refused.stderr, refused.stderr
    refused = cli("flow", "pave:/dev/zero", "--motion", str(tmp_path / "motion.csv"))   # never read: not a file
    assert refused.returncode == 2 and "pave:/dev/zero" in refused.stderr and "Traceback" not in refused.stderr


@pytest.mark.parametrize("args, message", [
    (["/no/such/dir", "--motion", "x.csv"], "no such directory or video file"),
    (["dir:{tmp}"], "--motion is required unless SOURCE is a flight log directory"),
    (["dir:{tmp}", "--motion", "{tmp}/missing.csv"], "missing.csv: no such file"),
    (["{log}"], "a flight log without recorded frames (fly with --record-frames)"),
])
def test_companion_flow_refuses_bad_input_with_what_and_where(tmp_path, args, message):
    (tmp_path / "a.png").write_bytes(b"")
    log = tmp_path / "log"
    log.mkdir()
    (log / "meta.json").write_text("{}")
    proc = cli("flow", *(a.format(tmp=tmp_path, log=log) for a in args), "--rate", "30")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert message in proc.stderr and "Traceback" not in proc.stderr


def test_heading_frame_truth_from_a_sitl_truth_csv(tmp_path):
    path = tmp_path / "truth.csv"
    path.write_text("t_s,vn_m_s,ve_m_s,yaw_rad\n0,1.0,0.0,0\n1,0.0,1.0,%r\n" % (math.pi / 2))
    truth = Truth(path)
    assert truth.at(0.0) == pytest.approx((1.0, 0.0)) and truth.at(1.0) == pytest.approx((1.0, 0.0), abs=1e-12)
    assert truth.at(2.0) is None

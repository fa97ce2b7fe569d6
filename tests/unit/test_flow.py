"""Optical flow on rendered sequences with known motion (companion/flow/, sitl/camera.py).

The SITL camera renders the true pose over a procedural floor; the flow estimator sees only the
images, the attitude at the previous frame, the gyro rates and the height, as on a vehicle.
"""

import math

import cv2
import numpy as np
import pytest

from companion.flow.geometry import ground_displacements, pixel_speed_limit_m_s
from companion.flow.velocity import FlowEstimator, FrameMotion
from profiles import load_profile
from sitl.camera import GroundCamera

PROFILE = load_profile("ardrone2")      # default camera: 320x240, 30 fps, 64 deg HFOV
DT = 1.0 / PROFILE.camera.rate_hz
RMS_LIMIT_M_S = 0.05                    # issue 4: velocity error RMS <= 0.05 m/s at 0.5-3 m/s, 1-6 m


def fly(camera, pose_and_rates, frames=40, post=None):
    """Run the estimator over a rendered sequence; returns the samples (per frame after the first)."""
    estimator = FlowEstimator(PROFILE.camera, PROFILE.flow)
    samples, previous = [], None
    for i in range(frames):
        t = i * DT
        position, roll, pitch, yaw, _ = pose_and_rates(t)
        image = camera.render(position, roll, pitch, yaw)
        if post is not None:
            image = post(image)
        rates = pose_and_rates(t - DT / 2)[4]
        h0 = -previous[0][2] if previous else -position[2]
        motion = FrameMotion(previous[1] if previous else roll, previous[2] if previous else pitch, rates, h0, -position[2])
        sample = estimator.process(image, t, motion)
        if sample is not None:
            samples.append(sample)
        previous = (position, roll, pitch)
    return samples


def rms(samples, forward, right=0.0):
    e = np.array([(s.forward_m_s - forward, s.right_m_s - right) for s in samples])
    return float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))


@pytest.fixture(scope="module")
def gravel():
    return GroundCamera(PROFILE.camera, "gravel", seed=1, noise_std=2.0)


@pytest.mark.parametrize("height_m", [1.0, 3.0, 6.0])
@pytest.mark.parametrize("speed_m_s", [0.5, 1.0, 2.0, 3.0])
def test_velocity_error_rms_on_rendered_motion(gravel, height_m, speed_m_s):
    heading = 0.4  # flying forward with a heading of 23 deg: the result is in the heading frame
    samples = fly(gravel, lambda t: (np.array([speed_m_s * t * math.cos(heading), speed_m_s * t * math.sin(heading),
                                               -height_m]), 0.0, 0.0, heading, (0.0, 0.0, 0.0)))
    assert len(samples) == 39
    assert rms(samples, speed_m_s) <= RMS_LIMIT_M_S
    assert min(s.quality_norm for s in samples) > 0.5 and min(s.inliers for s in samples) >= 20


def test_sideways_climbing_and_tilted_flight(gravel):
    # 1.5 m/s to the right while climbing 0.5 m/s, rolled 8 deg into the motion
    roll = math.radians(8)
    samples = fly(gravel, lambda t: (np.array([0.0, 1.5 * t, -2.0 - 0.5 * t]), roll, 0.0, 0.0, (0.0, 0.0, 0.0)))
    assert rms(samples, 0.0, 1.5) <= RMS_LIMIT_M_S


@pytest.mark.parametrize("axis", ["yaw", "roll", "pitch"])
def test_derotation_pure_rotation_gives_no_translation(gravel, axis):
    def pose(t):
        angle, rate = 0.15 * math.sin(2 * t), 0.3 * math.cos(2 * t)
        if axis == "yaw":
            return np.array([0.0, 0.0, -3.0]), 0.0, 0.0, 0.6 * t, (0.0, 0.0, 0.6)
        if axis == "roll":
            return np.array([0.0, 0.0, -3.0]), angle, 0.0, 0.0, (rate, 0.0, 0.0)
        return np.array([0.0, 0.0, -3.0]), 0.0, angle, 0.0, (0.0, rate, 0.0)

    assert rms(fly(gravel, pose, frames=60), 0.0) <= 0.02

    def no_gyro(t):
        position, roll, pitch, yaw, _ = pose(t)
        return position, roll, pitch, yaw, (0.0, 0.0, 0.0)

    # Without the gyro the rotation reads as motion (at 3 m, 0.3 rad/s of roll is ~0.9 m/s): derotation matters.
    assert rms(fly(gravel, no_gyro, frames=60), 0.0) > (0.02 if axis == "yaw" else 0.3)


def test_quality_follows_the_error_not_the_brightness(gravel):
    # Issue 14: accurate estimates on dark or blurred floors were flagged low quality (which in flight caps the
    # speed at flow.low_quality_speed_m_s); the quality now comes from how many features agree and how well.
    # A textureless floor (tracks of sensor noise only) stays low.
    def hover(t):
        return np.array([0.5 * t, 0.0, -2.0]), 0.0, 0.0, 0.0, (0.0, 0.0, 0.0)

    good = np.mean([s.quality_norm for s in fly(gravel, hover, frames=15)])
    uniform = GroundCamera(PROFILE.camera, "uniform", seed=1, noise_std=2.0)
    blank = fly(uniform, hover, frames=15)
    dark = fly(gravel, hover, frames=15, post=lambda img: (img * 0.08).astype(np.uint8))
    blurred = fly(gravel, hover, frames=15, post=lambda img: cv2.GaussianBlur(img, (0, 0), 4.0))
    assert good > 0.8
    assert np.mean([s.quality_norm for s in blank]) < PROFILE.flow.low_quality_norm
    for samples in (dark, blurred):
        assert rms(samples, 0.5) <= RMS_LIMIT_M_S
        assert min(s.quality_norm for s in samples) >= PROFILE.flow.low_quality_norm


def test_ground_displacement_geometry_exact_case():
    # A point straight below at t0 seen at normalised (0.1, 0) (image right = body right) at t1 from the same
    # height: the camera moved 0.1 h to the left.
    d = ground_displacements(np.array([[0.0, 0.0]]), np.array([[0.1, 0.0]]), 0.0, 0.0, (0, 0, 0), 0.1, 2.0, 2.0)
    assert d[0] == pytest.approx([0.0, -0.2, 0.0])


def test_pixel_speed_limit():
    # 25 px per frame at 30 fps, f = 256 px, 2 m up: 25 * 2 * 30 / 256 = 5.86 m/s
    assert pixel_speed_limit_m_s(25.0, 256.0, 2.0, 30.0) == pytest.approx(5.859375)


def test_floor_zones_change_what_the_camera_sees():
    from sitl.scenario import FloorZone, ZoneKind
    zones = (FloorZone(kind=ZoneKind.UNIFORM, center_ne_m=(0.0, 0.0), size_ne_m=(20.0, 20.0)),
             FloorZone(kind=ZoneKind.DARK, center_ne_m=(50.0, 0.0), size_ne_m=(20.0, 20.0), light=0.1))
    camera = GroundCamera(PROFILE.camera, "gravel", seed=1, noise_std=0.0, zones=zones)
    plain = GroundCamera(PROFILE.camera, "gravel", seed=1, noise_std=0.0)
    inside = camera.render(np.array([0.0, 0.0, -2.0]), 0.0, 0.0, 0.0)
    assert inside.std() == 0.0 and plain.render(np.array([0.0, 0.0, -2.0]), 0.0, 0.0, 0.0).std() > 10.0
    dark = camera.render(np.array([50.0, 0.0, -2.0]), 0.0, 0.0, 0.0)
    assert dark.mean() < 0.15 * plain.render(np.array([50.0, 0.0, -2.0]), 0.0, 0.0, 0.0).mean()


def test_frame_wire_format_round_trip_and_errors():
    import asyncio

    from companion.flow.frames import FrameError, decode_header, encode_frame, read_frame

    image = (np.arange(12 * 10) % 251).astype(np.uint8).reshape(10, 12)
    packet = encode_frame(7, 12.345, image)

    async def read(data):
        reader = asyncio.StreamReader()
        reader.feed_data(data)
        reader.feed_eof()
        return await read_frame(reader)

    async def read_all(data):
        reader = asyncio.StreamReader()
        reader.feed_data(data)
        reader.feed_eof()
        out = []
        while not reader.at_eof():
            out.append(await read_frame(reader))
        return out

    frame = asyncio.run(read(packet))
    assert frame.seq == 7 and frame.vehicle_time_s == 12.345 and np.array_equal(frame.image, image)
    with pytest.raises(FrameError, match="bad frame magic"):
        decode_header(b"XXXX" + packet[4:25])
    with pytest.raises(FrameError, match="beyond any frame"):
        decode_header(packet[:21] + (4096 * 4096 + 1).to_bytes(4, "little"))
    # A sound header on content this reader cannot use (a length that is not width x height, an unknown
    # format): read past, yielded without an image, and the next frame is read as usual.
    short = packet[:21] + (999).to_bytes(4, "little") + bytes(999)
    unknown = packet[:20] + bytes([0xEE]) + packet[21:]
    frames = asyncio.run(read_all(short + unknown + packet))
    assert [f.image is None for f in frames] == [True, True, False]
    assert "frame size 12x10 with 999 bytes" in frames[0].problem and "unsupported frame format 238" in frames[1].problem
    assert np.array_equal(frames[2].image, image)


def _motion_frames(n=30, speed=1.0, height=3.0):
    renderer = GroundCamera(PROFILE.camera, "gravel", seed=2, noise_std=2.0)
    return [renderer.render(np.array([speed * k * DT, 0.0, -height]), 0.0, 0.0, 0.0) for k in range(n)]


def _velocities_from_source(source, height=3.0):
    import asyncio

    async def collect():
        estimator, out, k = FlowEstimator(PROFILE.camera, PROFILE.flow), [], 0
        async for frame in source.frames():
            # the recorded motion's own time base: frame k was captured at k * DT
            sample = estimator.process(frame.image, k * DT, FrameMotion(0.0, 0.0, (0.0, 0.0, 0.0), height, height))
            k += 1
            if sample is not None:
                out.append(sample)
        return out

    return asyncio.run(collect())


def test_directory_source_replays_image_files(tmp_path):
    from companion.clock import RealClock
    from companion.flow.frames import DirectorySource

    for k, image in enumerate(_motion_frames()):
        cv2.imwrite(str(tmp_path / f"frame{k:04d}.png"), image)
    (tmp_path / "frame9999.png").write_bytes(b"not an image")  # skipped with a warning, not the end of the replay
    source = DirectorySource(tmp_path, RealClock(speedup=50.0), PROFILE.camera.rate_hz)
    samples = _velocities_from_source(source)
    assert len(samples) == 29 and rms(samples, 1.0) <= RMS_LIMIT_M_S and source.unreadable == 1


def test_video_file_source_decodes_with_opencv(tmp_path):
    from companion.clock import RealClock
    from companion.flow.frames import open_frame_source

    path = tmp_path / "flight.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), PROFILE.camera.rate_hz,
                             (PROFILE.camera.width_px, PROFILE.camera.height_px), False)
    writer.set(cv2.VIDEOWRITER_PROP_QUALITY, 95)
    for image in _motion_frames():
        writer.write(image)
    writer.release()
    source = open_frame_source(f"video:{path}", RealClock(speedup=50.0), PROFILE.camera.rate_hz)
    samples = _velocities_from_source(source)
    assert len(samples) == 29
    assert rms(samples, 1.0) <= RMS_LIMIT_M_S  # JPEG compression included


def test_frame_source_specs_are_checked():
    from companion.clock import RealClock
    from companion.flow.frames import open_frame_source

    for spec, message in (("video:/no/such.avi", "no such video file"), ("dir:/no/such", "no such directory"),
                          ("tcp:host:x", "is not a number"), ("usb:3", "unknown source kind"),
                          ("ardrone:", "give the drone's address")):
        with pytest.raises(ValueError, match=message):
            open_frame_source(spec, RealClock(), 30.0)


def test_motion_blur_smears_the_image():
    camera = GroundCamera(PROFILE.camera, "gravel", seed=1, noise_std=2.0)
    pose = (np.array([0.0, 0.0, -1.5]), np.array([3.0, 0.0, 0.0]), 0.0, 0.0, 0.0, (0.0, 0.0, 0.0))
    sharp = camera.render_exposure(*pose, exposure_s=0.0)
    blurred = camera.render_exposure(*pose, exposure_s=0.03)  # 9 cm of travel: ~15 px at 1.5 m
    assert cv2.Laplacian(blurred, cv2.CV_32F).var() < 0.5 * cv2.Laplacian(sharp, cv2.CV_32F).var()
    assert abs(float(blurred.mean()) - float(sharp.mean())) < 5.0  # blur, not a change of exposure


def _through_the_flow_node(frames):
    """Feed ``frames`` to a FlowNode (level attitude covering them on the vehicle's clock, 3 m up) until each is
    processed or rejected; returns the node and the (sample, frame) pairs it published."""
    import asyncio

    from companion.clock import SimClock
    from companion.flow.node import AttitudeHistory, FlowNode
    from companion.messages import AttitudeSample

    class Source:
        async def frames(self):
            for frame in frames:
                yield frame

    async def scenario():
        history, published = AttitudeHistory(), []
        for k in range(40):
            history.add(AttitudeSample(stamp_s=k * 0.01, roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.0, vehicle_time_s=k * 0.01))
        node = FlowNode(PROFILE, Source(), history, lambda: 3.0, lambda sample, frame: published.append((sample, frame)),
                        SimClock(), drop_when_busy=False)
        task = asyncio.create_task(node.run())
        for _ in range(2000):
            if node.frames_processed + node.frames_rejected == len(frames):
                break
            await asyncio.sleep(0.005)
        task.cancel()
        return node, published

    return asyncio.run(scenario())


def test_a_bad_frame_is_rejected_and_the_flow_goes_on():
    """A frame of another aspect ratio, a colour or float image, or one OpenCV fails on: counted, logged, skipped; the
    node keeps running and the frames after it give samples again (issue 12: one bad frame once ended the
    flight's whole TaskGroup)."""
    from companion.flow.frames import Frame

    good = _motion_frames(n=12)
    frames = ([Frame(k, k * DT, good[k]) for k in range(4)]
              + [Frame(4, 4 * DT, np.zeros((90, 160), np.uint8)),            # another aspect ratio
                 Frame(5, 5 * DT, good[5].astype(np.float32)),                # not 8-bit
                 Frame(6, 6 * DT, np.dstack([good[6]] * 3))]                  # colour
              + [Frame(k, k * DT, good[k]) for k in range(7, 12)])

    node, samples = _through_the_flow_node(frames)
    samples = [frame.seq for _, frame in samples]
    assert node.frames_rejected == 3 and node.frames_processed == len(frames) - 3
    assert samples[:3] == [1, 2, 3] and samples[3:] == [8, 9, 10, 11]  # frame 7 restarts the tracks


def test_a_frozen_camera_gives_no_flow_not_a_stop(caplog):
    """A camera that delivers its last buffer again (a stalled stream): the flow of two identical images is exactly
    zero with every feature agreeing, which would read as a confident stop while the vehicle moves. Such frames are
    rejected and counted, said when it starts and when it ends, and the flow resumes with the next moving frame."""
    import logging

    from companion.flow.frames import Frame

    good = _motion_frames(n=10)
    images = [good[0], good[1], good[2], good[2].copy(), good[2].copy(), good[2].copy(), good[6], good[7], good[8]]
    frames = [Frame(k, k * DT, image) for k, image in enumerate(images)]

    with caplog.at_level(logging.INFO, logger="companion.flow"):
        node, samples = _through_the_flow_node(frames)
    samples = [sample for sample, _ in samples]
    assert node.frames_frozen == 3 and node.frames_rejected == 3
    # no sample at zero speed: frames 1-2 move, the frozen ones give nothing, frame 7 follows the restart of frame 6
    speeds = [math.hypot(s.forward_m_s, s.right_m_s) for s in samples]
    assert len(samples) == 4 and min(speeds) > 0.5, speeds
    assert "camera frozen" in caplog.text and "camera moving again after 3 identical frames" in caplog.text


def test_each_pixel_shows_the_floor_where_its_lens_ray_meets_the_ground():
    # The renderer's homography against the geometry done pixel by pixel: a distorted lens, a tilted and yawed
    # pose; each pixel's ray (undistorted, camera -> body -> NED) meets z = 0 at a point whose texture value,
    # sampled bilinearly, is the pixel's grey level (to the renderer's rounding: 1 grey level).
    import dataclasses

    from companion.flow.geometry import camera_to_body, normalized_points
    from sitl.camera import TEXTURE_RESOLUTION_M, make_texture
    from sitl.dynamics import rotation_body_to_ned
    cam = dataclasses.replace(PROFILE.camera, distortion=(-0.25, 0.06, 0.001, -0.002, 0.0))
    camera = GroundCamera(cam, "gravel", seed=5, noise_std=0.0)
    position, roll, pitch, yaw = np.array([3.2, -1.7, -1.8]), 0.12, -0.08, 2.3   # 1.8 m: the full-resolution level
    image = camera.render(position, roll, pitch, yaw)
    texture = make_texture("gravel", 5).astype(float)
    size = texture.shape[0]
    rng = np.random.default_rng(1)
    pixels = rng.uniform([0, 0], [cam.width_px - 1, cam.height_px - 1], (200, 2)).round()
    rays = np.column_stack([normalized_points(pixels, cam), np.ones(len(pixels))])
    ned = rays @ (rotation_body_to_ned(roll, pitch, yaw) @ camera_to_body(cam.mount_yaw_rad)).T
    ground = position + ned * (-position[2] / ned[:, 2:3])
    tx, ty = ground[:, 1] / TEXTURE_RESOLUTION_M, -ground[:, 0] / TEXTURE_RESOLUTION_M
    x0, y0 = np.floor(tx).astype(int), np.floor(ty).astype(int)
    fx, fy = tx - x0, ty - y0

    def at(x, y):
        return texture[y % size, x % size]
    expected = ((1 - fx) * (1 - fy) * at(x0, y0) + fx * (1 - fy) * at(x0 + 1, y0) + (1 - fx) * fy * at(x0, y0 + 1)
                + fx * fy * at(x0 + 1, y0 + 1))
    seen = image[pixels[:, 1].astype(int), pixels[:, 0].astype(int)].astype(float)
    assert np.max(np.abs(seen - expected)) <= 1.0 + 1e-9, np.max(np.abs(seen - expected))


def test_the_rotation_between_two_frames_comes_from_the_attitude_at_their_capture_times():
    # Derotation's rates (AttitudeHistory.rotation_rates): the attitude's change between the two capture times as
    # mean body rates, interpolated between samples and across yaw's +-pi wrap; the gyro's own (noisy) rates in
    # the samples are not used.
    import math

    from companion.flow.node import AttitudeHistory
    from companion.geometry import euler_rates_to_body
    from companion.messages import AttitudeSample

    history = AttitudeHistory()
    for k in range(11):   # 100 Hz; roll and pitch ramps, yaw through +pi; the gyro says something else
        t = 10.0 + 0.01 * k
        history.add(AttitudeSample(stamp_s=t, roll_rad=0.1 + 0.5 * (t - 10.0), pitch_rad=-0.2 * (t - 10.0),
                                   yaw_rad=math.remainder(3.1 + 1.0 * (t - 10.0), 2 * math.pi),
                                   roll_rate_rad_s=9.0, pitch_rate_rad_s=9.0, yaw_rate_rad_s=9.0, vehicle_time_s=t))
    t0, t1 = 10.015, 10.048   # between samples
    roll0, roll1 = 0.1 + 0.5 * 0.015, 0.1 + 0.5 * 0.048
    expected = euler_rates_to_body(0.5 * (roll0 + roll1), -0.2 * 0.5 * (0.015 + 0.048), 0.5, -0.2, 1.0)
    assert history.rotation_rates(t0, t1) == pytest.approx(expected, abs=1e-9)

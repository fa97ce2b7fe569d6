"""The SITL's down-facing camera: a perspective view of a textured ground plane from the true pose.

Textures are procedural and seeded, periodic (they tile without seams) and multi-scale, so they
hold trackable detail from 1 m to 10 m of altitude: ``grass`` (1/f noise with fine blades),
``gravel`` (stones of 1-6 cm on 1/f shading), ``tiles`` (30 cm tiles with grout and per-tile shade)
and ``uniform`` (a textureless floor with sensor-level noise only). One texture pixel is
``TEXTURE_RESOLUTION_M``; the renderer picks the mip level whose resolution matches the ground
sampling distance, so distant floors do not alias.

For every output pixel the (distorted) lens ray is precomputed; each frame maps the rays onto the
ground (z = 0) through the true pose, a homography of the rays (``cv2.perspectiveTransform``), samples
the texture with ``cv2.remap`` (wrapping at the tile edges), then applies exposure gain and sensor noise.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np

from companion.flow.geometry import camera_matrix, camera_to_body
from sitl.dynamics import rotation_body_to_ned

TEXTURE_RESOLUTION_M = 0.005
TEXTURE_SIZE_PX = 2048            # 10.24 m of floor per tile
TEXTURES = ("grass", "gravel", "tiles", "uniform")
UNKNOWN_FORMAT = 0xEE   # camera_unreadable: a pixel format code no frame reader knows


def _pink_noise(rng: np.random.Generator, size: int, beta: float) -> np.ndarray:
    """Periodic noise with a 1/f^beta amplitude spectrum, scaled to zero mean and unit std."""
    white = rng.standard_normal((size, size))
    f = np.fft.fftfreq(size)
    radius = np.sqrt(f[:, None] ** 2 + f[None, :] ** 2)
    radius[0, 0] = 1.0
    spectrum = np.fft.fft2(white) / radius ** beta
    spectrum[0, 0] = 0.0
    noise = np.real(np.fft.ifft2(spectrum))
    return (noise - noise.mean()) / noise.std()


@functools.lru_cache(maxsize=8)
def make_texture(kind: str, seed: int = 0, size_px: int = TEXTURE_SIZE_PX) -> np.ndarray:
    """A periodic grey texture (uint8, size x size) of one of ``TEXTURES``."""
    if kind not in TEXTURES:
        raise ValueError(f"unknown texture {kind!r}; one of {', '.join(TEXTURES)}")
    rng = np.random.default_rng(seed)
    if kind == "uniform":
        image = 128.0 + 1.0 * rng.standard_normal((size_px, size_px))
    elif kind == "grass":
        base = _pink_noise(rng, size_px, 1.0)
        blades = _pink_noise(rng, size_px, 0.3)
        image = 110.0 + 28.0 * base + 18.0 * blades
    elif kind == "gravel":
        image = 120.0 + 20.0 * _pink_noise(rng, size_px, 1.2)
        count = int(size_px * size_px / 600)
        centres = rng.integers(0, size_px, (count, 2))
        radii = rng.uniform(1.0, 6.0, count) * 0.01 / TEXTURE_RESOLUTION_M / 2.0
        shades = rng.uniform(-60.0, 60.0, count)
        for (x, y), r, shade in zip(centres, radii, shades):
            for dx in (-size_px, 0, size_px):  # draw wrapped copies near the edges
                for dy in (-size_px, 0, size_px):
                    cx, cy = x + dx, y + dy
                    if -r <= cx < size_px + r and -r <= cy < size_px + r:
                        cv2.circle(image, (int(cx), int(cy)), int(max(r, 1)), float(120.0 + shade), -1, cv2.LINE_AA)
        image += 6.0 * rng.standard_normal((size_px, size_px))
    else:  # tiles
        tile = int(round(0.30 / TEXTURE_RESOLUTION_M))
        n = size_px // tile
        shades = rng.uniform(90.0, 170.0, (n, n))
        image = np.kron(shades, np.ones((tile, tile)))
        image = np.pad(image, ((0, size_px - image.shape[0]), (0, size_px - image.shape[1])), mode="wrap")
        grout = np.zeros(size_px, dtype=bool)
        grout[(np.arange(size_px) % tile) < 3] = True
        image[grout, :] = 60.0
        image[:, grout] = 60.0
        image += 10.0 * _pink_noise(rng, size_px, 0.8) + 4.0 * rng.standard_normal((size_px, size_px))
    return np.clip(image, 0, 255).astype(np.uint8)


@functools.lru_cache(maxsize=8)
def _mip_levels(kind: str, seed: int) -> tuple[np.ndarray, ...]:
    levels = [make_texture(kind, seed)]
    while levels[-1].shape[0] > 64:
        levels.append(cv2.pyrDown(levels[-1], borderType=cv2.BORDER_WRAP if hasattr(cv2, "BORDER_WRAP") else cv2.BORDER_REFLECT))
    return tuple(levels)


class GroundCamera:
    """Renders what the down-facing camera sees from a pose; deterministic for a given ``rng``."""

    def __init__(self, camera, texture: str = "gravel", seed: int = 0, noise_std: float = 2.0,
                 rng: np.random.Generator | None = None, zones=()):
        """``zones``: sitl.scenario.FloorZone rectangles rendered textureless, reflective or dark."""
        self.camera = camera
        self.texture, self.seed = texture, seed
        self.noise_std = noise_std
        self.rng = rng if rng is not None else np.random.default_rng(seed)
        h, w = camera.height_px, camera.width_px
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        pixels = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
        normalized = cv2.undistortPoints(pixels, camera_matrix(camera), np.asarray(camera.distortion, dtype=np.float64))
        n = normalized.reshape(h, w, 2).astype(np.float32)
        self._x, self._y = n[..., 0].copy(), n[..., 1].copy()   # undistorted normalised ray of every pixel
        self._xy = n.reshape(-1, 1, 2).copy()                   # the same, as cv2.perspectiveTransform takes them
        self._xy_box = (float(n[..., 0].min()), float(n[..., 0].max()), float(n[..., 1].min()), float(n[..., 1].max()))
        self._camera_to_body = camera_to_body(camera.mount_yaw_rad)
        self._levels = _mip_levels(texture, seed)
        self.zones = tuple(zones)

    def _noise(self, shape, std: float) -> np.ndarray:
        """Gaussian sensor noise (float32): OpenCV's generator, 4x faster than numpy's, seeded from ``rng`` for
        every frame, so the frames stay the same for the same seed whatever else uses OpenCV's generator."""
        cv2.setRNGSeed(int(self.rng.integers(2 ** 31 - 1)))
        noise = np.empty(shape, dtype=np.float32)
        cv2.randn(noise, 0.0, float(std))
        return noise

    def render(self, position_ned_m, roll_rad: float, pitch_rad: float, yaw_rad: float, gain: float = 1.0) -> np.ndarray:
        """The grey image (uint8, height x width) seen from this pose; above the horizon is white sky."""
        cam = self.camera
        h_px, w_px = cam.height_px, cam.width_px
        rot = rotation_body_to_ned(roll_rad, pitch_rad, yaw_rad) @ self._camera_to_body
        height = -float(position_ned_m[2])
        # mip level: texture resolution close to the ground sampling distance at the image centre
        gsd = max(height, 1e-3) / cam.fx_px
        level = int(np.clip(math.floor(math.log2(max(gsd / TEXTURE_RESOLUTION_M, 1.0))), 0, len(self._levels) - 1))
        tex = self._levels[level]
        res = TEXTURE_RESOLUTION_M * (2 ** level)
        size = tex.shape[0]
        # Shift by whole tiles near the camera (cv2.remap wraps the rest; its fixed-point maps need small values).
        off_x = size * math.floor(position_ned_m[1] / res / size)
        off_y = size * math.floor(-position_ned_m[0] / res / size)
        # The ray r = rot @ (x, y, 1) meets the ground at h / r_down along it: north = n0 + h r_north / r_down,
        # east = e0 + h r_east / r_down. In texture pixels (x = east / res - off_x, y = -north / res - off_y) that
        # is a homography of (x, y, 1), applied to every pixel's ray in one OpenCV call.
        k = height / res
        cx, cy = position_ned_m[1] / res - off_x, -position_ned_m[0] / res - off_y
        homography = np.array([cx * rot[2] + k * rot[1], cy * rot[2] - k * rot[0], rot[2]])
        maps = cv2.perspectiveTransform(self._xy, homography).reshape(h_px, w_px, 2)
        image = cv2.remap(tex, maps, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        # r_down is affine in (x, y): its least value over the rays' bounding box says whether any ray misses
        x0, x1, y0, y1 = self._xy_box
        sky = None
        if rot[2, 2] + min(rot[2, 0] * x0, rot[2, 0] * x1) + min(rot[2, 1] * y0, rot[2, 1] * y1) <= 0.05:
            sky = (rot[2, 0] * self._x + rot[2, 1] * self._y + rot[2, 2]) <= 0.05
        if self.zones or gain != 1.0:
            image = image.astype(np.float32)
            if self.zones:
                east = (maps[..., 0] + np.float32(off_x)) * np.float32(res)
                north = (maps[..., 1] + np.float32(off_y)) * np.float32(-res)
            for zone in self.zones:
                (cn, ce), (sn, se) = zone.center_ne_m, zone.size_ne_m
                inside = (np.abs(north - cn) <= sn / 2) & (np.abs(east - ce) <= se / 2)
                if not inside.any():
                    continue
                kind = zone.kind.value
                if kind == "uniform":
                    image[inside] = 128.0
                elif kind == "reflective":  # glare: most of the light is a bright, structureless sheen
                    image[inside] = 200.0 + 0.1 * (image[inside] - 128.0)
                else:
                    image[inside] *= np.float32(zone.light)
            if gain != 1.0:
                image *= np.float32(gain)
            if self.noise_std > 0.0:
                image += self._noise(image.shape, self.noise_std)
            image = np.clip(image, 0, 255).astype(np.uint8)
        elif self.noise_std > 0.0:
            image = cv2.add(image, self._noise(image.shape, self.noise_std), dtype=cv2.CV_8U)   # saturating
        if sky is not None:
            image[sky] = 255
        return image

    def uniform(self, gain: float = 1.0, grey: float = 128.0) -> np.ndarray:
        """A floor without texture (the textureless fault): one grey, and the sensor's noise."""
        image = np.full((self.camera.height_px, self.camera.width_px), grey * gain, dtype=np.float32)
        if self.noise_std > 0.0:
            image += self._noise(image.shape, self.noise_std)
        return np.clip(image, 0, 255).astype(np.uint8)

    def render_exposure(self, position_ned_m, velocity_ned_m_s, roll_rad: float, pitch_rad: float, yaw_rad: float,
                        euler_rates_rad_s, exposure_s: float, gain: float = 1.0, samples: int = 4) -> np.ndarray:
        """Motion blur: the mean of ``samples`` renders over the exposure that ends now (the pose moved back
        along the velocity and the attitude rates). ``exposure_s = 0`` is one sharp render."""
        if exposure_s <= 0.0:
            return self.render(position_ned_m, roll_rad, pitch_rad, yaw_rad, gain)
        noise, self.noise_std = self.noise_std, 0.0
        try:
            acc = np.zeros((self.camera.height_px, self.camera.width_px), dtype=np.float32)
            for k in range(samples):
                tau = exposure_s * k / max(samples - 1, 1)
                acc += self.render(np.asarray(position_ned_m) - tau * np.asarray(velocity_ned_m_s),
                                   roll_rad - tau * euler_rates_rad_s[0], pitch_rad - tau * euler_rates_rad_s[1],
                                   yaw_rad - tau * euler_rates_rad_s[2], gain)
        finally:
            self.noise_std = noise
        image = acc / samples
        if noise > 0.0:
            image += self._noise(image.shape, noise)
        return np.clip(image, 0, 255).astype(np.uint8)


class CameraServer:
    """The simulated camera's stream (``--camera tcpin:HOST:PORT``), for both simulators that carry one (the
    MAVLink SITL, sitl/server.py, and the simulated Pelican, sitl/pelican.py): frames of the scenario's floor
    rendered from the true pose, framed by ``companion.flow.frames.encode_frame`` with the simulator's time.

    ``fault(kind)`` gives the scenario's camera faults now in force (``camera_dropout``: nothing sent;
    ``camera_frozen``: the last image again; ``textureless``: a uniform floor; ``camera_resized``: half size;
    ``camera_unreadable``: a well-framed packet of an unknown pixel format, its bytes from ``garbage_rng``).
    Paced, a client that does not keep up has frames dropped, never queued; in lockstep (``lockstep``) every
    frame is written, as the companion reads them all."""

    def __init__(self, profile, scenario, connection: str, fault, garbage_rng: np.random.Generator,
                 lockstep: bool = False, encoder=None):
        """``encoder``: a factory of per-client encoders with ``encode(seq, timestamp_ms, image) -> bytes`` (the
        simulated AR.Drone's PaVE + H.264, companion.flow.pave.PaveEncoder: each client's stream starts with its
        own key frame); None: the project's raw frames (companion.flow.frames.encode_frame)."""
        self.profile, self.scenario, self.connection = profile, scenario, connection
        self.fault, self.garbage_rng, self.lockstep = fault, garbage_rng, lockstep
        self.encoder = encoder
        self._encoders: dict = {}
        self.camera: GroundCamera | None = None
        self.clients: list = []
        self._server = None
        self._frozen_image = None
        self.frames_sent = self.frames_written = self.frames_dropped = 0

    async def open(self) -> None:
        import asyncio

        from drivers.mavlink.link import parse_connection

        endpoint = parse_connection(self.connection)
        if endpoint.kind != "tcpin":
            raise ValueError(f"--camera {self.connection!r}: the camera stream is served over TCP (tcpin:HOST:PORT)")
        cam = self.scenario.camera
        self.camera = GroundCamera(self.profile.camera, cam.floor.value, cam.floor_seed, cam.noise_grey,
                                   np.random.default_rng(self.scenario.seed + 1), cam.zones)

        async def client(reader, writer):
            if self.encoder is not None:
                self._encoders[writer] = self.encoder()
            self.clients.append(writer)
            try:
                await reader.read()  # until the client goes away
            except ConnectionError:
                pass
            finally:
                self.clients.remove(writer)
                self._encoders.pop(writer, None)
                writer.close()

        self._server = await asyncio.start_server(client, endpoint.host, endpoint.port)

    def close(self) -> None:
        if self._server is not None:
            self._server.close()
        for client in self.clients:
            client.close()

    def send(self, stamp_s: float, truth, euler_rates, floor: bool = True) -> None:
        """One frame of the vehicle at ``truth`` (sitl.dynamics.VehicleState), stamped ``stamp_s``; ``euler_rates``
        blur it over the scenario's exposure. ``floor`` False: a camera that does not look at the floor (the
        AR.Drone's front camera, its default video channel): a uniform picture."""
        from companion.flow.frames import HEADER, MAGIC, encode_frame
        from sitl.scenario import FaultKind

        if not self.clients or self.fault(FaultKind.CAMERA_DROPOUT) is not None:
            return
        t, cam = truth, self.scenario.camera
        frozen = self.fault(FaultKind.CAMERA_FROZEN) is not None
        if frozen and self._frozen_image is not None:
            image = self._frozen_image
        elif self.fault(FaultKind.TEXTURELESS) is not None or not floor:
            image = self.camera.uniform(cam.gain)
        else:
            rates = euler_rates if cam.exposure_s > 0 else (0.0, 0.0, 0.0)
            image = self.camera.render_exposure(t.position_ned_m, t.velocity_ned_m_s, t.roll_rad, t.pitch_rad,
                                                t.yaw_rad, rates, cam.exposure_s, cam.gain)
        self._frozen_image = image if frozen else None
        if self.fault(FaultKind.CAMERA_RESIZED) is not None:
            image = np.ascontiguousarray(image[::2, ::2])
        unreadable = self.fault(FaultKind.CAMERA_UNREADABLE) is not None
        packet = None
        if self.encoder is None:
            packet = encode_frame(self.frames_sent, stamp_s, image)
            if unreadable:   # a well-framed packet of an unknown format
                packet = HEADER.pack(MAGIC, self.frames_sent, stamp_s, image.shape[1], image.shape[0],
                                     UNKNOWN_FORMAT, image.size) + self.garbage_rng.bytes(image.size)
        for writer in list(self.clients):
            if writer.is_closing():
                continue
            if self.encoder is not None:
                packet = self._encoded(writer, stamp_s, image, unreadable)
            if not self.lockstep and writer.transport.get_write_buffer_size() > 4 * len(packet):
                self.frames_dropped += 1   # a slow reader: drop, never queue (in lockstep the reader keeps up)
                continue
            writer.write(packet)
            self.frames_written += 1
        self.frames_sent += 1

    def _encoded(self, writer, stamp_s: float, image: np.ndarray, unreadable: bool) -> bytes:
        """A client's next frame through its own encoder; ``unreadable``: a well-framed PaVE frame of garbage."""
        from companion.flow.pave import FRAME_P, encode_header

        timestamp_ms = round(stamp_s * 1000)
        if unreadable:
            garbage = self.garbage_rng.bytes(image.size // 8)
            return encode_header(self.frames_sent, timestamp_ms, len(garbage), FRAME_P,
                                 size=(image.shape[1], image.shape[0])) + garbage
        return self._encoders[writer].encode(self.frames_sent, timestamp_ms, image)

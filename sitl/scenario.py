"""SITL scenarios: the world around the simulated vehicle (wind, sensors, start pose, seed), from YAML.

A scenario is a file like ``sitl/scenarios/calm.yaml``; shipped ones are named without the path
(``calm``, ``wind-moderate``). Everything random is drawn from one generator seeded by ``seed``, so
a scenario flies the same way every time. The vehicle itself (mass, lags, drag, autopilot
behaviour) comes from the profile's ``sim`` section. Keys are documented in docs/sitl.md.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from pathlib import Path

from companion.config import from_mapping, load_yaml_file
from companion.config.schema import spec
from companion.config.yamlio import resolve_named_file, shipped_names

SCENARIO_VERSION = 1
SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"


@dataclass(frozen=True, slots=True, kw_only=True)
class WindSettings:
    mean_ned_m_s: tuple[float, float, float] = spec((0.0, 0.0, 0.0), unit="m/s", minimum=-30.0, maximum=30.0,
                                                    doc="mean wind [north, east, down] (the air moves this way)")
    gust_std_m_s: float = spec(0.0, unit="m/s", minimum=0.0, maximum=20.0,
                               doc="standard deviation of the gusts per horizontal axis (Ornstein-Uhlenbeck)")
    gust_tau_s: float = spec(2.0, unit="s", minimum=0.05, maximum=600.0, doc="correlation time of the gusts")


class BootState(enum.Enum):
    WARM = "warm"   # the autopilot has been powered for minutes: every boot milestone has passed
    COLD = "cold"   # the SITL starts at power-on: arming refused for ~23 s on ArduPilot, GUIDED for ~42 s with GPS


class PositionSourceSetting(enum.Enum):
    DEFAULT = "default"   # the personality's recorded setup: ArduPilot flow + rangefinder, PX4 GPS
    GPS = "gps"
    FLOW = "flow"
    NONE = "none"


@dataclass(frozen=True, slots=True, kw_only=True)
class AutopilotScenario:
    """The simulated autopilot's situation (its behaviour is the profile's ``sim.autopilot`` personality)."""

    boot: BootState = spec(BootState.WARM, doc="warm: started long ago; cold: the SITL starts at power-on")
    position: PositionSourceSetting = spec(PositionSourceSetting.DEFAULT,
                                           doc="the autopilot's own position source: gps, flow (its own optical flow "
                                               "and rangefinder, relative and drifting), none, or the personality's "
                                               "recorded default")
    position_noise_m: float = spec(0.1, unit="m", minimum=0.0, maximum=50.0,
                                   doc="gps: noise of its local position per axis (PX4 SIH: 0.11-0.15 m)")
    barometer: bool = spec(True, doc="HIGHRES_IMU carries a pressure altitude (false: the pressure bits are unset)")


@dataclass(frozen=True, slots=True, kw_only=True)
class RangefinderSettings:
    enabled: bool = spec(True, doc="a downward rangefinder is fitted (DISTANCE_SENSOR)")
    min_range_m: float = spec(0.2, unit="m", minimum=0.0, maximum=10.0, doc="closest valid reading")
    max_range_m: float = spec(7.0, unit="m", minimum=0.1, maximum=200.0,
                              doc="farthest valid reading; beyond it the sensor reports max_range + 1 m")
    noise_m: float = spec(0.02, unit="m", minimum=0.0, maximum=5.0, doc="reading noise, standard deviation")


@dataclass(frozen=True, slots=True, kw_only=True)
class OdometrySettings:
    """The errors of the vehicle's own velocity estimate (the autopilot's, or the AR.Drone's navdata): white
    noise, a slowly varying drift (Ornstein-Uhlenbeck), a constant bias and a scale error, in body axes."""

    noise_m_s: float = spec(0.03, unit="m/s", minimum=0.0, maximum=5.0, doc="white noise per axis")
    drift_std_m_s: float = spec(0.0, unit="m/s", minimum=0.0, maximum=5.0,
                                doc="slowly varying error per axis (recorded: PX4 SIH 0.20-0.24, ArduPilot flow 0.07)")
    drift_tau_s: float = spec(2.0, unit="s", minimum=0.05, maximum=600.0, doc="correlation time of that error")
    bias_frd_m_s: tuple[float, float] = spec((0.0, 0.0), unit="m/s", minimum=-2.0, maximum=2.0,
                                             doc="constant bias [forward, right]")
    scale_error_pct: float = spec(0.0, unit="%", minimum=-50.0, maximum=50.0, doc="reads (1 + this/100) x the truth")


@dataclass(frozen=True, slots=True, kw_only=True)
class ImuSettings:
    attitude_noise_rad: float = spec(0.0, unit="deg", minimum=0.0, maximum=10.0,
                                     doc="white noise on each reported roll/pitch/yaw (recorded: PX4 SIH 0.01-0.02)")
    attitude_error_rad: float = spec(0.0, unit="deg", minimum=0.0, maximum=10.0,
                                     doc="slowly varying, smooth error of the reported attitude per axis "
                                         "(recorded: PX4 SIH 0.85, ArduCopter SITL 0.05-0.07)")
    attitude_error_tau_s: float = spec(5.0, unit="s", minimum=0.1, maximum=600.0,
                                       doc="correlation time of that error (recorded: PX4 SIH 3-6 s, ArduCopter 8-13 s)")
    gyro_noise_rad_s: float = spec(0.0, unit="deg/s", minimum=0.0, maximum=100.0, doc="gyro noise per axis")
    accel_noise_m_s2: float = spec(0.05, unit="m/s^2", minimum=0.0, maximum=10.0, doc="accelerometer noise per axis")
    baro_noise_m: float = spec(0.1, unit="m", minimum=0.0, maximum=10.0, doc="barometric altitude noise (HIGHRES_IMU)")


class FloorTexture(enum.Enum):
    GRASS = "grass"
    GRAVEL = "gravel"
    TILES = "tiles"
    UNIFORM = "uniform"   # textureless: optical flow has nothing to track


class ZoneKind(enum.Enum):
    UNIFORM = "uniform"        # a textureless patch (fresh concrete, a tarpaulin)
    REFLECTIVE = "reflective"  # a glossy floor: washed-out, low-contrast, bright
    DARK = "dark"              # a lighting change: the zone is lit by ``light`` times the normal light


@dataclass(frozen=True, slots=True, kw_only=True)
class FloorZone:
    """A rectangle of the floor, axis-aligned in the local frame, that looks different."""

    kind: ZoneKind = spec(doc="uniform, reflective or dark")
    center_ne_m: tuple[float, float] = spec(unit="m", minimum=-1e4, maximum=1e4, doc="centre [north, east]")
    size_ne_m: tuple[float, float] = spec(unit="m", minimum=0.01, maximum=1e4, doc="extent [north, east]")
    light: float = spec(0.15, unit="1", minimum=0.0, maximum=10.0, doc="dark zones: relative illumination")


@dataclass(frozen=True, slots=True, kw_only=True)
class CameraSimSettings:
    """The rendered down-facing camera (its intrinsics and rate are the profile's ``camera`` section)."""

    floor: FloorTexture = spec(FloorTexture.GRAVEL, doc="procedural floor texture: grass, gravel, tiles, uniform")
    floor_seed: int = spec(0, minimum=0, maximum=2**31 - 1, doc="seed of the floor texture")
    noise_grey: float = spec(2.0, unit="grey", minimum=0.0, maximum=100.0, doc="sensor noise, grey levels (0-255)")
    gain: float = spec(1.0, unit="1", minimum=0.01, maximum=10.0, doc="exposure gain (below 1 darker)")
    exposure_s: float = spec(0.0, unit="s", minimum=0.0, maximum=0.5, doc="exposure time: motion blur; 0 = sharp")
    zones: tuple[FloorZone, ...] = spec((), doc="floor zones that look different (textureless, reflective, dark)")


class FaultKind(enum.Enum):
    RANGEFINDER_DROPOUT = "rangefinder_dropout"   # no DISTANCE_SENSOR
    RANGEFINDER_STUCK = "rangefinder_stuck"       # DISTANCE_SENSOR repeats the reading from the fault's start
    ODOMETRY_DROPOUT = "odometry_dropout"         # no ODOMETRY nor LOCAL_POSITION_NED (the autopilot's estimate)
    ODOMETRY_GLITCH = "odometry_glitch"           # the autopilot's velocity reads ``value`` m/s north too fast
    CAMERA_DROPOUT = "camera_dropout"             # no camera frames
    CAMERA_FROZEN = "camera_frozen"               # the frame from the fault's start, sent again and again
    CAMERA_UNREADABLE = "camera_unreadable"       # frames in a pixel format no reader knows, of noise
    CAMERA_RESIZED = "camera_resized"             # frames of half the profile's width and height
    TEXTURELESS = "textureless"                   # the floor seen as one uniform grey (only the sensor's noise)
    ATTITUDE_NAN = "attitude_nan"                 # ATTITUDE and ATTITUDE_QUATERNION carry NaN
    ATTITUDE_OUT_OF_RANGE = "attitude_out_of_range"   # ATTITUDE's roll reads ``value`` rad (beyond +/- pi: none)
    WIND_GUST = "wind_gust"                       # ``value`` m/s more wind from the south (blowing north)
    LINK_CUT = "link_cut"                         # nothing sent nor received on the MAVLink links
    MAVLINK_FLOOD = "mavlink_flood"               # ``value`` malformed packets per second on every link, besides
    BATTERY_DROP = "battery_drop"                 # the battery reports ``value`` % left (a failing pack)
    NAVDATA_DEMO_ONLY = "navdata_demo_only"       # the simulated AR.Drone acknowledges general:navdata_demo FALSE
                                                  # and stays in demo mode (15 Hz, no time nor raw measures): a
                                                  # drone that did not take its configuration
    EMERGENCY = "emergency"                       # the simulated AR.Drone cuts its motors at start_s (its emergency
                                                  # state, as after a collision or a blocked propeller): it falls
    PILOT_TAKEOVER = "pilot_takeover"             # at start_s the pilot's R/C mode switch selects Position mode
                                                  # (PX4: an R/C mode change takes over from offboard, docs.px4.io
                                                  # "Offboard Mode"); the autopilot holds there. The simulated
                                                  # Pelican: the pilot flips the serial switch (R/C channel 5) off
                                                  # and holds the vehicle on the sticks
    SERIAL_GARBAGE = "serial_garbage"             # the simulated Pelican: ``value`` bytes of line noise before
                                                  # every frame it sends (a loose connector, a noisy cable)
    SERIAL_UNPLUGGED = "serial_unplugged"         # the simulated Pelican's cable pulled: its pty closed (and the
                                                  # link to it removed), a new one in its place when it ends


@dataclass(frozen=True, slots=True, kw_only=True)
class Fault:
    """A fault injected from ``start_s`` of simulated time for ``duration_s`` (the fault-injection matrix:
    sitl/faults.yaml)."""

    kind: FaultKind = spec(doc=", ".join(k.value for k in FaultKind))
    start_s: float = spec(unit="s", minimum=0.0, maximum=1e6, doc="simulated time it starts")
    duration_s: float = spec(1e6, unit="s", minimum=0.0, maximum=1e6, doc="how long it lasts (default: to the end)")
    value: float = spec(0.0, unit="1", minimum=-10000.0, maximum=10000.0,
                        doc="odometry_glitch: m/s; wind_gust: m/s; attitude_out_of_range: rad; mavlink_flood: "
                            "packets/s; battery_drop: %; serial_garbage: bytes before each frame; other kinds: unused")

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.start_s + self.duration_s


@dataclass(frozen=True, slots=True, kw_only=True)
class Scenario:
    scenario_version: int = spec(minimum=1, maximum=SCENARIO_VERSION, doc="format version")
    name: str = spec("", doc="free text")
    seed: int = spec(1, minimum=0, maximum=2**31 - 1, doc="seed of every random process")
    physics_rate_hz: float = spec(400.0, unit="Hz", minimum=200.0, maximum=5000.0, doc="fixed integration rate")
    start_ned_m: tuple[float, float, float] = spec((0.0, 0.0, 0.0), unit="m", minimum=-1e4, maximum=0.0,
                                                   doc="true start position; the vehicle starts landed if down = 0")
    start_yaw_rad: float = spec(0.0, unit="deg", minimum=-360.0, maximum=360.0, doc="true start heading")
    wind: WindSettings = spec(WindSettings(), doc="wind and gusts")
    imu: ImuSettings = spec(ImuSettings(), doc="attitude and inertial sensors")
    rangefinder: RangefinderSettings = spec(RangefinderSettings(), doc="downward rangefinder")
    odometry: OdometrySettings = spec(OdometrySettings(), doc="errors of the vehicle's own velocity estimate")
    autopilot: AutopilotScenario = spec(AutopilotScenario(), doc="boot state and position source of the autopilot")
    camera: CameraSimSettings = spec(CameraSimSettings(), doc="the rendered down-facing camera")
    payload_kg: float = spec(0.0, unit="kg", minimum=0.0, maximum=50.0,
                             doc="extra mass carried: the true hover thrust rises above the profile's")
    battery_initial_pct: float = spec(100.0, unit="%", minimum=1.0, maximum=100.0, doc="charge at start")
    faults: tuple[Fault, ...] = spec((), doc="faults injected at given simulated times (docs/sitl.md#faults)")

    def fault(self, kind: FaultKind, t_s: float) -> Fault | None:
        """The fault of this kind active at ``t_s`` (None: none)."""
        for f in self.faults:
            if f.kind is kind and f.active(t_s):
                return f
        return None


def shipped_scenarios() -> list[str]:
    return shipped_names(SCENARIO_DIR)


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load and validate a scenario; raises ConfigError naming the file, key and line of every problem."""
    path = resolve_named_file(name_or_path, SCENARIO_DIR, "scenario")
    data, lines = load_yaml_file(path)
    return from_mapping(Scenario, data, str(path), lines)

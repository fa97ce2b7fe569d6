"""The ``companion`` command line. Every sub-command's ``--help`` explains what it does and its inputs."""

from __future__ import annotations

import argparse
import logging
import math
import sys
from pathlib import Path

from companion.config import ConfigError, Problem
from companion.units import rad_to_deg

log = logging.getLogger("companion")

EXIT_OK, EXIT_BAD_INPUT = 0, 2


def _table_rows(distance_m, step_m: float) -> list[int]:
    """Indices of the first sample at or past each multiple of ``step_m`` along the path (one row each)."""
    import numpy as np
    targets = np.arange(0.0, float(distance_m[-1]) + step_m, step_m) if len(distance_m) else np.zeros(0)
    rows = np.unique(np.searchsorted(distance_m, targets - 1e-9))
    return rows[rows < len(distance_m)].tolist()


def _cmd_plan(args: argparse.Namespace) -> int:
    from companion.mission.mission_file import load_mission
    from companion.planning.speed_profile import speed_profile
    from companion.planning.trajectory import PlannerConfig, TurnKind, merged_text, plan_trajectory
    from profiles import load_profile

    from companion.mission.limits import check_mission_limits

    profile = load_profile(args.profile)
    mission = load_mission(args.mission)
    # the same limits as a flight: a mission `demo` and `run` refuse is refused here too (the profile's odometry)
    check_mission_limits(profile, mission, args.mission, profile.estimation.odometry_source.value)
    points, periodic = mission.route()
    plan = plan_trajectory(points, periodic, PlannerConfig.from_profile(profile))
    prof = speed_profile(plan, args.step_m)
    env = profile.envelope
    lines = [f"mission {mission.name or args.mission}: {len(mission.waypoints_ned_m)} waypoints, "
             f"{'periodic' if mission.periodic else 'open'} route" + (f", {mission.laps} laps" if mission.laps else ""),
             f"profile {profile.name}: v_at_max {env.v_at_max_m_s} m/s, v_ct_max {env.v_ct_max_m_s} m/s, "
             f"R_conf {env.r_conf_m} m, a_xy_max {env.a_xy_max_m_s2} m/s^2, a_turn_max {env.a_turn_m_s2} m/s^2, "
             f"t_rv_max {env.t_rv_max_s} s, v_stall_turn {env.v_stall_turn_m_s} m/s"]
    if (merged := merged_text(plan)) is not None:
        lines.append(merged)
    shown = plan.waypoints if not args.unique else plan.waypoints[: len(mission.waypoints_ned_m) + 1]
    lines.append(f"\n{'#':>3} {'north':>8} {'east':>8} {'alt':>6} {'L_in[m]':>8} {'alpha[deg]':>10} {'kind':>8} "
                 f"{'R[m]':>8} {'V_turn':>7} {'s_end[m]':>8}")
    for i, wp in enumerate(shown):
        n, e, d = wp.position_ned_m
        radius = f"{wp.turn_radius_m:8.4f}" if wp.turn_radius_m is not None else f"{'-':>8}"
        alpha = f"{rad_to_deg(wp.inner_angle_rad):10.1f}" if wp.kind not in (TurnKind.END, TurnKind.SINGLE) else f"{'-':>10}"
        lines.append(f"{i:>3} {n:8.3f} {e:8.3f} {-d:6.2f} {wp.segment_length_m:8.3f} {alpha} {wp.kind.value:>8} "
                     f"{radius} {wp.turn_speed_m_s:7.4f} {wp.straight_end_m:8.3f}")
    lines.append(f"\nplanned speed along the route (every {args.table_step_m:g} m):")
    lines.append(f"{'s[m]':>8} {'v_plan[m/s]':>11} {'phase':>9}")
    rows = _table_rows(prof.distance_m, args.table_step_m)
    lines.extend(f"{s_m:8.2f} {v:11.3f} {prof.phase[i]:>9}" for i, s_m, v in
                 zip(rows, prof.distance_m[rows].tolist(), prof.speed_m_s[rows].tolist()))
    length_m = float(prof.distance_m[-1])
    mean_v = length_m / prof.duration_s if prof.duration_s > 0 else math.nan
    lines.append(f"\npath length {length_m:.2f} m, time at plan {prof.duration_s:.1f} s, "
                 f"mean speed {mean_v:.2f} m/s, max {float(prof.speed_m_s.max()):.2f} m/s")
    out = sys.stdout
    out.write("\n".join(lines) + "\n")
    if args.plot:
        from companion.plotting import plot_plan
        plot_plan(plan, prof, f"{mission.name or args.mission} with profile {profile.name}", args.plot)
        print(f"plot written to {args.plot}", file=out)
    return EXIT_OK


def _cmd_profile(args: argparse.Namespace) -> int:
    from companion.config.schema import describe, to_mapping
    from profiles import load_profile, shipped_profiles
    from profiles.schema import Profile

    if args.action == "list":
        for name in shipped_profiles():
            p = load_profile(name)
            print(f"{name:12} {p.description}")
        return EXIT_OK
    if args.action == "keys":
        if args.markdown:
            print("| key | unit | range | default | meaning |\n|---|---|---|---|---|")
        for key, unit, bounds, default, doc in describe(Profile):
            if args.markdown:
                print(f"| `{key}` | {unit} | {bounds} | {default} | {doc} |")
            else:
                print(f"{key:48} {unit:12} {bounds:22} {default:10} {doc}")
        return EXIT_OK
    if not args.name:
        raise ConfigError("companion profile", [Problem("", f"'{args.action}' needs a profile name or file")])
    profile = load_profile(args.name)
    if args.action == "check":
        print(f"{args.name}: ok ({profile.name})")
        return EXIT_OK
    import yaml
    print(yaml.safe_dump(to_mapping(profile), sort_keys=False), end="")
    return EXIT_OK


def _cmd_sitl(args: argparse.Namespace) -> int:
    from companion.flight import run_sitl
    from profiles import load_profile
    from sitl.scenario import load_scenario

    profile, scenario = load_profile(args.profile), load_scenario(args.scenario)
    if args.autopilot:
        import dataclasses
        from profiles.schema import AutopilotKind
        profile = dataclasses.replace(profile, sim=dataclasses.replace(profile.sim, autopilot=AutopilotKind(args.autopilot)))
    default = {"mavlink": ["udpout:127.0.0.1:14540", "udpout:127.0.0.1:14550"],
               "ardrone2": ["ardrone:127.0.0.1:5556:5554"], "pelican": ["pelican:"]}[args.vehicle]
    connections = args.connect or default
    for c in connections:
        if c != "pelican:":   # a pty with no link to it
            _check_connection(c)
    if any(c.startswith("ardrone:") for c in connections) and len(connections) > 1:
        raise ConfigError("--connect", [Problem("", "the simulated AR.Drone (ardrone:...) takes one --connect")])
    if any(c.startswith("pelican:") for c in connections) and len(connections) > 1:
        raise ConfigError("--connect", [Problem("", "the simulated Pelican (pelican:[LINK]) takes one --connect")])
    for extra in (args.camera, args.lockstep):
        if extra:
            _check_connection(extra)
    run_sitl(profile, scenario, connections, args.speedup, Path(args.truth) if args.truth else None, args.duration,
             args.camera, args.lockstep)
    return EXIT_OK


def _check_connection(connection: str) -> None:
    from drivers import connection_kind
    try:
        connection_kind(connection)
    except ValueError as exc:
        raise ConfigError("--connect", [Problem("", str(exc))]) from None


def _report_runs(log_dir: Path, run: int | None, plots_dir: Path | None, plots: bool = True) -> None:
    """Print the report of ``run``, or of every run flown; summary.json and plots in LOGDIR (one run) or
    LOGDIR/run-N (several)."""
    from companion.report import analyse, flown_runs, format_report, load_flight, plot_report, write_summary

    data = load_flight(log_dir)  # read once for every run
    if run is not None:
        runs = [run]
    else:
        runs = flown_runs(data)
        runs = runs if len(runs) > 1 else [None]
    for run in runs:
        report, arrays = analyse(log_dir, run, data)
        out = Path(plots_dir or log_dir) / (f"run-{run}" if len(runs) > 1 else "")
        out.mkdir(parents=True, exist_ok=True)
        print(format_report(report))
        print(f"summary: {write_summary(report, out)}")
        if plots:
            print("plots: " + ", ".join(str(p) for p in plot_report(report, arrays, out)))


def _print_outcome(outcome, log_dir: Path, plots: bool = True) -> int:
    print(f"\nflight {'COMPLETED' if outcome.completed else 'NOT completed'}: {outcome.message} "
          f"(log: {log_dir})")
    try:
        _report_runs(log_dir, None, None, plots)
    except ValueError as exc:
        print(f"no report: {exc}", file=sys.stderr)
        return 1
    return EXIT_OK if outcome.completed else 1


def _cmd_run(args: argparse.Namespace) -> int:
    from companion.flight import default_log_dir, load_flight_inputs, run_companion

    from companion.store import default_state_dir
    from profiles import load_profile

    if args.mission:
        profile, mission = load_flight_inputs(args.profile, args.mission, args.laps)
    else:
        profile, mission = load_profile(args.profile), None
    for link in args.gcs or []:
        _check_connection(link)
    connection = args.connect or profile.driver_uri
    _check_connection(connection)
    log_dir = Path(args.log_dir) if args.log_dir else default_log_dir(
        (mission.name or Path(args.mission).stem) if mission else "stored-mission")
    odometry = args.odometry or profile.estimation.odometry_source.value
    if odometry == "flow" and not args.camera:
        raise ConfigError("--odometry", [Problem("", "flow needs --camera (tcp:HOST:PORT, v4l2:/dev/video0, video:FILE, "
                                                     "cv:URL or dir:PATH)")])
    if args.camera:
        from companion.clock import RealClock
        from companion.flow.frames import open_frame_source
        try:
            open_frame_source(args.camera, RealClock(), profile.camera.rate_hz)
        except (ValueError, OSError) as exc:
            raise ConfigError("--camera", [Problem("", str(exc))]) from None
    state_dir = Path(args.state_dir) if args.state_dir else default_state_dir()
    gcs_signing = _gcs_signing(args, state_dir) if args.gcs else None
    outcome = run_companion(profile, mission, connection, log_dir, args.speedup, args.on_stop,
                            odometry=odometry, camera=args.camera, gcs=args.gcs, arm_timeout_s=args.arm_timeout,
                            lockstep=args.lockstep, state_dir=state_dir,
                            wait_for_start=args.wait_for_start, then=args.then,
                            local_int_scale=float(args.local_int_scale), gcs_timeout_s=args.gcs_timeout or None,
                            record_frames=args.record_frames, gcs_signing=gcs_signing)
    return _print_outcome(outcome, log_dir, not args.no_plots)


def _cmd_demo(args: argparse.Namespace) -> int:
    from companion.flight import demo

    for link in args.gcs or []:
        _check_connection(link)
    gcs_signing = _gcs_signing(args, Path(args.state_dir) if args.state_dir else None) if args.gcs else None
    outcome, log_dir, wall_s = demo(args.profile, args.mission, args.scenario, args.speedup,
                                    Path(args.log_dir) if args.log_dir else None, args.laps, args.autopilot,
                                    args.odometry, gcs=args.gcs, then=args.then, wait_for_start=args.wait_for_start,
                                    state_dir=Path(args.state_dir) if args.state_dir else None,
                                    local_int_scale=float(args.local_int_scale),
                                    gcs_timeout_s=args.gcs_timeout or None, arm_timeout_s=args.arm_timeout,
                                    lockstep=args.lockstep, record_frames=args.record_frames,
                                    vehicle=args.vehicle, gcs_signing=gcs_signing)
    code = _print_outcome(outcome, log_dir, not args.no_plots)
    print(f"wall-clock time {wall_s:.1f} s")
    return code


def _cmd_report(args: argparse.Namespace) -> int:
    try:
        _report_runs(Path(args.logdir), args.run, Path(args.plots) if args.plots else None, not args.no_plots)
    except (ValueError, KeyError, FileNotFoundError) as exc:
        raise ConfigError(args.logdir, [Problem("", str(exc))]) from None
    return EXIT_OK


def _cmd_flow(args: argparse.Namespace) -> int:
    import json

    from companion.config.schema import from_mapping
    from companion.flow.frames import FrameError, ImageSequence, VideoFile
    from companion.flow.replay import ReplayError, Truth, open_motion, plot_replay, replay, statistics, write_rows
    from profiles import load_profile
    from profiles.schema import Profile

    source = Path(args.source.partition(":")[2] if args.source.startswith(("dir:", "video:", "pave:")) else args.source)
    log_dir = source if (source / "meta.json").is_file() else None
    try:
        if log_dir is not None:
            if not (log_dir / "frames").is_dir():
                raise ReplayError(f"{log_dir}: a flight log without recorded frames (fly with --record-frames)")
            meta = json.loads((log_dir / "meta.json").read_text())
            profile = (load_profile(args.profile) if args.profile else
                       from_mapping(Profile, meta["profile_data"], str(log_dir / "meta.json")))
            frames_at = log_dir / "frames"
        else:
            profile = load_profile(args.profile or "sitl-quad")
            frames_at = source
        if not (frames_at.is_dir() or frames_at.is_file()):
            raise ReplayError(f"{args.source}: no such directory or video file")
        motion_path = Path(args.motion) if args.motion else log_dir
        if motion_path is None:
            raise ReplayError("--motion is required unless SOURCE is a flight log directory (attitude, gyro and "
                              "height for each frame: a flight's flow.csv, a motion CSV or a .tlog)")
        motion = open_motion(motion_path)
        truth_path = Path(args.truth) if args.truth else (log_dir / "truth.csv" if log_dir is not None else None)
        truth = Truth(truth_path) if truth_path is not None and truth_path.is_file() else None
        if args.truth and truth is None:
            raise ReplayError(f"{args.truth}: no such file")
        if args.source.startswith("pave:"):
            from companion.flow.pave import PaveFile
            capture = PaveFile(frames_at)
            frames, total, restarted = capture, capture.frame_count, frozenset()
            origin = (f"{frames_at} ({capture.frame_count} PaVE frames from the first key frame, "
                      f"{capture.before_key} before it; capture times from the PaVE timestamps)")
            name_of = lambda f: f"{frames_at.name}#{f.seq}"   # noqa: E731
        elif frames_at.is_dir():
            sequence = ImageSequence(frames_at, args.rate)
            frames, total, restarted = sequence, len(sequence), sequence.restarted
            origin = f"{frames_at} ({total} frames, capture times from {sequence.origin})"
            name_of = lambda f: sequence.files[f.seq].name   # noqa: E731
        elif frames_at.is_file():
            video = VideoFile(frames_at, args.rate)
            frames, total, restarted = video, video.frame_count, frozenset()
            origin, name_of = f"{frames_at} (container timestamps)", (lambda f: f"{frames_at.name}#{f.seq}")
    except (ReplayError, FrameError, KeyError, ValueError) as exc:
        raise ConfigError(args.source, [Problem("", str(exc))]) from None
    out = Path(args.out) if args.out else (log_dir or Path(".")) / "flow_replay.csv"
    print(f"frames: {origin}\nmotion: {motion.source}" + (f"\ntruth: {truth.source}" if truth else ""), flush=True)
    step = max(1, (total or 1000) // 10)

    def progress(done):
        if done % step == 0:
            print(f"  {done}{'/' + str(total) if total else ''} frames", file=sys.stderr, flush=True)

    try:
        result = replay(frames, motion, profile.camera, profile.flow, truth, restarted, name_of, progress)
    except FrameError as exc:
        raise ConfigError(args.source, [Problem("", str(exc))]) from None
    stats = statistics(result, profile.flow.low_quality_norm)
    write_rows(result, out)
    out.with_suffix(".json").write_text(json.dumps(stats, indent=2))
    print(_format_flow_stats(stats))
    written = [out, out.with_suffix(".json")]
    if not args.no_plot and result.samples:
        written.append(plot_replay(result, out.with_suffix(".png"), f"optical flow replay: {frames_at}",
                                   profile.flow.low_quality_norm))
    print("wrote " + ", ".join(str(p) for p in written))
    return EXIT_OK if result.samples else 1


def _format_flow_stats(stats: dict) -> str:
    lines = [f"{stats['samples']} samples from {stats['frames']} frames ({stats['rejected']} rejected, "
             f"{stats['no_motion']} without motion)"]
    if "process_ms" in stats:
        lines[-1] += f"; flow {stats['process_ms']['p50']:.1f} ms a frame (p50), {stats['process_ms']['p99']:.1f} ms (p99)"
    if "flight" in stats:
        f = stats["flight"]
        lines.append(f"against the flight's own samples: {f['compared']} compared, largest difference "
                     f"{f['max_difference_m_s']:.2g} m/s")

    def pct(e):
        return (f"n {e['n']:5d}  RMS {e['rms_m_s']:.3f}  p50 {e['p50_m_s']:.3f}  p95 {e['p95_m_s']:.3f}  "
                f"max {e['max_m_s']:.3f} m/s" if e["n"] else "n     0")

    if "error" in stats:
        lines.append(f"error against truth: {pct(stats['error'])}")
        lines.append(f"  quality >= {stats['error_trusted']['quality_min']:.2f} (trusted in flight): "
                     f"{pct(stats['error_trusted'])}")
        for band in stats["error_by_quality"]:
            lines.append(f"  quality {band['quality_from']:.1f}-{band['quality_to']:.1f}: {pct(band)}")
    return "\n".join(lines)


DEFAULT_GCS_CLIENT = "udpout:127.0.0.1:14551"


def _describe_mission(mission, out) -> None:
    points = mission.waypoints_ned_m
    lap = sum(math.dist(a, b) for a, b in zip(points, points[1:] + ((points[0],) if mission.periodic else ())))
    kind = "periodic" if mission.periodic else "open"
    laps = f", {mission.laps} laps" if mission.laps else (", repeats until stopped" if mission.periodic else "")
    print(f"mission {mission.name or '-'}: {len(points)} waypoints, {kind} route{laps}, {lap:.2f} m per lap, "
          f"yaw {mission.yaw_mode.value}", file=out)
    print(f"{'#':>3} {'north[m]':>9} {'east[m]':>9} {'alt[m]':>7} {'leg[m]':>7}", file=out)
    for i, p in enumerate(points):
        leg = math.dist(points[i - 1], p) if i else 0.0
        print(f"{i:>3} {p[0]:9.3f} {p[1]:9.3f} {-p[2]:7.2f} {leg:7.2f}", file=out)


def _client_signing(args):
    """The ground-station tools sign with --signing-key, or the state directory's key when there is one."""
    from companion.store import default_state_dir
    from drivers.mavlink.signing import SigningConfig, SigningError

    if args.signing_key == "none":
        return None
    path = Path(args.signing_key) if args.signing_key else default_state_dir() / "signing.key"
    if not args.signing_key and not path.exists():
        return None
    try:
        return SigningConfig.from_key_file(path, link_id=1)
    except SigningError as exc:
        raise ConfigError("--signing-key", [Problem("", str(exc))]) from None


def _gcs_signing(args, state_dir: Path | None):
    """run/demo: the --gcs links' signing (--gcs-signing, --signing-key, --gcs-allow); ``state_dir`` None (a demo
    without --state-dir, whose state directory is new): only a --signing-key can be used."""
    from drivers.mavlink.signing import SigningError, parse_allow_list, resolve_signing

    try:
        allowed = parse_allow_list(args.gcs_allow)
    except ValueError as exc:
        raise ConfigError("--gcs-allow", [Problem("", str(exc))]) from None
    path = Path(args.signing_key) if args.signing_key else state_dir / "signing.key" if state_dir else None
    try:
        signing = resolve_signing(args.gcs_signing, path, allowed)
    except SigningError as exc:
        raise ConfigError("--signing-key", [Problem("", str(exc))]) from None
    if allowed and signing is None:
        raise ConfigError("--gcs-allow", [Problem("", "needs signing: a system id is only known for a signed frame")])
    return signing


def _cmd_keygen(args: argparse.Namespace) -> int:
    from companion.store import default_state_dir
    from drivers.mavlink.signing import SigningError, new_passphrase, write_key_file

    path = Path(args.key) if args.key else (Path(args.state_dir) if args.state_dir else default_state_dir()) / "signing.key"
    passphrase = sys.stdin.readline().strip() if args.passphrase_stdin else new_passphrase()
    try:
        write_key_file(path, passphrase, force=args.force)
    except SigningError as exc:
        raise ConfigError(str(path), [Problem("", str(exc))]) from None
    print(f"wrote {path} (mode 0600). The companion now requires signing on its --gcs links (--gcs-signing auto).")
    if not args.passphrase_stdin:
        print("Give every ground station this passphrase (it is in the file only; it is not logged):\n"
              f"  {passphrase}\n"
              f"  MAVProxy:       signing key {passphrase}\n"
              "  QGroundControl: the same passphrase as its MAVLink 2 signing key (docs/security.md)\n"
              "  companion mission/param/command on another machine: that machine's own 'companion keygen "
              "--passphrase-stdin'")
    return EXIT_OK


def _client_call(args, work):
    """Run ``work(client)`` against the companion at --connect, printing progress; exit 1 on failure."""
    import asyncio

    from companion.mission.client import ClientError, GroundClient
    _check_connection(args.connect)

    async def main():
        async with GroundClient(args.connect, args.target_system, args.target_component, timeout_s=args.timeout,
                                progress=lambda text: print(text, file=sys.stderr),
                                signing=_client_signing(args)) as client:
            return await work(client)

    try:
        return asyncio.run(main())
    except ClientError as exc:
        print(f"companion {args.command}: {exc}", file=sys.stderr)
        raise SystemExit(1) from None


def _cmd_mission(args: argparse.Namespace) -> int:
    from companion.mission.items import mission_from_items, mission_to_items
    from companion.mission.mission_file import load_mission, write_mission

    if args.action in ("upload", "show") and not args.file:
        raise ConfigError("companion mission", [Problem("", f"'{args.action}' needs a mission FILE")])
    if args.action == "show":
        mission = load_mission(args.file)
        _describe_mission(mission, sys.stdout)
        if args.write:
            write_mission(mission, args.write)
            print(f"written to {args.write}")
        if args.plot:
            from companion.planning.speed_profile import speed_profile
            from companion.planning.trajectory import PlannerConfig, plan_trajectory
            from companion.plotting import plot_plan
            from profiles import load_profile
            profile = load_profile(args.profile)
            points, periodic = mission.route()
            plan = plan_trajectory(points, periodic, PlannerConfig.from_profile(profile))
            plot_plan(plan, speed_profile(plan, 0.05), f"{mission.name or args.file} with profile {profile.name}",
                      args.plot)
            print(f"plot written to {args.plot}")
        return EXIT_OK
    if args.action == "upload":
        mission = load_mission(args.file)
        _client_call(args, lambda client: client.upload(mission_to_items(mission)))
        print(f"uploaded {args.file}: {len(mission.waypoints_ned_m)} waypoints")
        return EXIT_OK
    if args.action == "clear":
        _client_call(args, lambda client: client.clear())
        print("mission cleared")
        return EXIT_OK
    items = _client_call(args, lambda client: client.download())
    if not items:
        print("no mission on the companion")
        return EXIT_OK
    mission = mission_from_items(items, f"download from {args.connect}", "downloaded")
    _describe_mission(mission, sys.stdout)
    if args.file:
        write_mission(mission, args.file)
        print(f"written to {args.file}")
    return EXIT_OK


def _cmd_param(args: argparse.Namespace) -> int:
    from companion.params import BY_NAME, PARAMS

    if args.action == "list":
        values = _client_call(args, lambda client: client.param_list())
        for p in PARAMS:
            if p.name in values:
                print(f"{p.name:16} {values[p.name]:10.4g}   {p.doc}")
        for name in sorted(set(values) - set(BY_NAME)):
            print(f"{name:16} {values[name]:10.4g}")
        return EXIT_OK
    if not args.name:
        raise ConfigError("companion param", [Problem("", f"'{args.action}' needs a parameter NAME")])
    name = args.name.upper()
    if name not in BY_NAME:
        raise ConfigError("companion param", [Problem(name, "unknown parameter; 'companion param list' shows them: "
                                                            + ", ".join(BY_NAME))])
    if args.action == "get":
        print(f"{name} = {_client_call(args, lambda client: client.param_get(name)):g}")
        return EXIT_OK
    if args.value is None:
        raise ConfigError("companion param", [Problem(name, "'set' needs a VALUE")])
    try:
        value = float(args.value)
    except ValueError:
        raise ConfigError("companion param", [Problem(name, f"{args.value!r} is not a number")]) from None
    print(f"{name} = {_client_call(args, lambda client: client.param_set(name, value)):g}")
    return EXIT_OK


def _numbers(args: argparse.Namespace, counts: tuple[int, ...], usage: str) -> list[float]:
    values = args.values
    if len(values) not in counts:
        raise ConfigError("companion command", [Problem(args.action, f"usage: companion command {usage}")])
    try:
        return [float(v) for v in values]
    except ValueError as exc:
        raise ConfigError("companion command", [Problem(args.action, f"not a number: {exc}")]) from None


def _cmd_command(args: argparse.Namespace) -> int:
    from drivers.mavlink.conventions import mavlink

    action = args.action
    if action == "goto":
        north, east, down = _numbers(args, (3,), "goto NORTH EAST DOWN (metres, local NED: DOWN < 0 is up)")
        _client_call(args, lambda client: client.position_target(north, east, down))
        print(f"goto ({north:g}, {east:g}, {down:g}): sent, not refused")
        return EXIT_OK
    if action == "start":
        params = [(_numbers(args, (0, 1), "start [ITEM]") or [0.0])[0], 0.0]
    elif action == "speed":
        params = [1.0, (_numbers(args, (0, 1), "speed [M/S]") or [-2.0])[0], -1.0]
    else:
        _numbers(args, (0,), action)
        params = [1.0] if action == "continue" else [0.0]
    command = {"start": mavlink.MAV_CMD_MISSION_START, "pause": mavlink.MAV_CMD_DO_PAUSE_CONTINUE,
               "continue": mavlink.MAV_CMD_DO_PAUSE_CONTINUE, "land": mavlink.MAV_CMD_NAV_LAND,
               "rtl": mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, "speed": mavlink.MAV_CMD_DO_CHANGE_SPEED}[action]
    _client_call(args, lambda client: client.command(command, *params))
    print(f"{action}: accepted")
    return EXIT_OK


def _add_client_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", default=DEFAULT_GCS_CLIENT,
                   help=f"where the companion's ground-station link is (default {DEFAULT_GCS_CLIENT}, matching "
                        "'companion run --gcs udpin:0.0.0.0:14551')")
    p.add_argument("--target-system", type=int, default=1, help="the companion's system id (default 1)")
    p.add_argument("--target-component", type=int, default=191, help="the companion's component id (default 191)")
    p.add_argument("--timeout", type=_positive(float), default=5.0, help="seconds to wait for answers (default 5)")
    p.add_argument("--signing-key", metavar="PATH",
                   help="sign with this key file and accept only signed answers (default: "
                        "~/.local/state/companion/signing.key when it exists; 'none': unsigned)")


def _positive(kind, allow_zero: bool = False):
    """An argparse type: a number of ``kind`` above 0 (or at least 0), else a message saying so."""
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not (value >= 0 if allow_zero else value > 0):
            raise argparse.ArgumentTypeError(f"must be {'0 or more' if allow_zero else 'positive'}, got {text}")
        return value
    return parse


def _add_flight_arguments(p: argparse.ArgumentParser, default_profile: str, default_speedup: float | None = 1.0,
                          speedup_help: str | None = None) -> None:
    p.add_argument("--profile", default=default_profile, help=f"vehicle profile (default {default_profile})")
    p.add_argument("--odometry", choices=["vehicle", "vehicle-position", "flow"],
                   help="what the estimate takes horizontal motion from: vehicle = the autopilot's own velocity "
                        "(ODOMETRY, or LOCAL_POSITION_NED on ArduPilot); vehicle-position = its position estimate "
                        "(GPS, or its own flow sensor); flow = the down-facing camera's optical "
                        "flow, with the odometry envelope on the speed (default: the profile's "
                        "estimation.odometry_source)")
    p.add_argument("--arm-timeout", type=_positive(float), default=90.0, metavar="S",
                   help="how long to keep asking while the autopilot refuses the take-off mode or arming, showing "
                        "its reasons (default 90: a cold ArduCopter refuses arming for ~23 s and GUIDED for ~42 s "
                        "with GPS)")
    p.add_argument("--laps", type=_positive(int), help="override the mission's number of laps (periodic missions)")
    p.add_argument("--speedup", type=_positive(float), default=default_speedup,
                   help=speedup_help or "run this many times faster than real time (simulation only: the SITL must "
                        f"run with the same --speedup; default {default_speedup:g}; 10 is sustained on 2 cores)")
    p.add_argument("--log-dir", help="flight log directory (default flights/DATE-TIME-MISSION)")
    p.add_argument("--record-frames", action="store_true",
                   help="with --odometry flow: write every camera frame the flow processes into LOGDIR/frames "
                        "(lossless PNG, with timestamps.csv), so 'companion flow LOGDIR' can replay it offline "
                        "(about 60 kB a frame at 320x240: 1.8 MB/s at 30 fps)")
    p.add_argument("--no-plots", action="store_true",
                   help="after the flight, print the report and write summary.json but no PNG plots (about 2 s "
                        "less on 2 cores; 'companion report LOGDIR' draws them later)")


def _add_service_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--gcs", action="append", metavar="CONNECTION",
                   help="a link for ground stations (repeatable), e.g. udpin:0.0.0.0:14551: missions, parameters and "
                        "commands for component 191 (they are also answered on the autopilot link)")
    p.add_argument("--then", choices=["land", "hover"], default="land",
                   help="after the route: land (default), or hover and wait for ground-station commands")
    p.add_argument("--wait-for-start", action="store_true",
                   help="stay on the ground until a ground station sends MAV_CMD_MISSION_START")
    p.add_argument("--state-dir", help="where uploads and parameter sets persist (default ~/.local/state/companion; "
                                       "demo: LOGDIR/state)")
    p.add_argument("--gcs-timeout", type=_positive(float, allow_zero=True), default=60.0, metavar="S",
                   help="hovering with nothing to do (after the route with --then hover, paused, in position mode) "
                        "and no ground station heard for S seconds of flight: land (default 60; 0 = never)")
    p.add_argument("--gcs-signing", choices=["auto", "require", "off"], default="auto",
                   help="MAVLink 2 signing on the --gcs links (docs/security.md): require = only frames signed with "
                        "the key are handled, the rest dropped and counted, and what the companion sends is signed; "
                        "auto (default) = require when the key file exists ('companion keygen'), else off; off = "
                        "anyone who reaches the link can command the vehicle")
    p.add_argument("--signing-key", metavar="PATH",
                   help="the key file (default STATE_DIR/signing.key, written by 'companion keygen')")
    p.add_argument("--gcs-allow", metavar="SYSIDS",
                   help="with signing: only these ground-station system ids, comma-separated (e.g. 255,250)")
    p.add_argument("--local-int-scale", choices=["1e4", "1e7"], default="1e4",
                   help="MISSION_ITEM_INT local x/y scaling: 1e4 (MAVLink spec, default) or 1e7 (MAVProxy's "
                        "default, which scales every positional command like latitude)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="companion",
        description="GPS-denied waypoint navigation for multirotors on odometry alone (Pestana et al. 2013). "
                    "Run 'companion COMMAND --help' for each command.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n"
               "  companion demo                    # fly the square in the SITL, land, print the metrics\n"
               "  companion demo --mission octagon          # in lockstep: as fast as the machine goes\n"
               "  companion demo --no-lockstep --speedup 1   # paced in real time, as a real flight\n"
               "  companion demo --odometry flow              # fly on the rendered camera's optical flow\n"
               "  companion sitl --profile sitl-quad          # a simulator for any MAVLink tool\n"
               "  companion run --profile sitl-quad --connect mavlink:udpin:127.0.0.1:14540 --mission hexagon\n"
               "  companion report flights/LOGDIR   # Table 1 metrics and plots of a flight\n"
               "  companion plan square --profile ardrone2 --plot square.png\n"
               "  companion profile keys            # every profile key with unit, range and meaning\n"
               "  companion profile check my.yaml   # validate a profile file\n")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    plan = sub.add_parser(
        "plan", help="plan a mission with a profile: turns, turn speeds and the speed profile",
        description="Plan a mission: for every waypoint the inner angle alpha, the turn radius "
                    "R = (R_conf/2) sin(alpha/2)/(1 - sin(alpha/2)), how it is flown (arc, stall turn, straight "
                    "through, end point), the turn speed V_turn = min(sqrt(R a_turn_max), segment limits) and where the "
                    "straight ends; then the planned speed v_plan along the route as if flown exactly. "
                    "Nothing is flown.")
    plan.add_argument("mission", help="mission YAML file (docs/missions.md), or a shipped mission: square, hexagon, "
                                      "octagon, pretest01-square")
    plan.add_argument("--profile", default="ardrone2", help="shipped profile name or YAML file (default: ardrone2)")
    plan.add_argument("--plot", metavar="PNG", help="also draw the path (top view) and the speed profile to this PNG")
    plan.add_argument("--step-m", type=_positive(float), default=0.05, help="path sampling step in metres (default 0.05)")
    plan.add_argument("--table-step-m", type=_positive(float), default=1.0, help="spacing of the printed speed table (default 1 m)")
    plan.add_argument("--unique", action="store_true", help="for missions with laps, list only the first lap's waypoints")
    plan.set_defaults(func=_cmd_plan)

    prof = sub.add_parser("profile", help="list, show, check or document vehicle profiles",
                          description="Vehicle profiles hold the paper's parameter set, gains, limits and models. "
                                      "'list' the shipped ones, 'show NAME' prints one fully resolved (defaults "
                                      "filled in), 'check FILE' validates a file, 'keys' documents every key.")
    prof.add_argument("action", choices=["list", "show", "check", "keys"])
    prof.add_argument("name", nargs="?", help="profile name or file (for show and check)")
    prof.add_argument("--markdown", action="store_true", help="keys: print a Markdown table (docs/profiles.md)")
    prof.set_defaults(func=_cmd_profile)

    sitl = sub.add_parser(
        "sitl", help="run the built-in simulator: a point-mass quadrotor behind a MAVLink autopilot endpoint",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="The built-in SITL: the profile's 'sim' section gives the vehicle (mass, lags, drag) and "
                    "which autopilot it is (px4 or ardupilot: a personality recorded from the real one, "
                    "docs/sitl.md), the scenario the world (wind, sensor errors, seed, the autopilot's boot "
                    "state and position source). It speaks MAVLink as system 1, component 1, as that autopilot "
                    "does: the same messages, units and frames (ArduPilot: no ODOMETRY, LOCAL_POSITION_NED only "
                    "with a position, a barometer above sea level once it has an origin; PX4: ODOMETRY in "
                    "LOCAL_NED, EVENT messages instead of STATUSTEXT), the same refusals, boot delays and "
                    "failsafes. Ground truth goes only to --truth, never over MAVLink. Stop it with Ctrl-C.",
        epilog="examples:\n"
               "  companion sitl                               # PX4-style ports: 14540 (offboard), 14550 (GCS)\n"
               "  companion sitl --connect udpin:0.0.0.0:14560  # wait for clients on a port\n"
               "  companion sitl --profile ardrone2 --scenario wind-moderate --truth truth.csv\n"
               "  companion sitl --vehicle pelican --profile pelican --camera tcpin:127.0.0.1:5600\n"
               "                                               # an AscTec AutoPilot on a pty (its path printed)\n")
    sitl.add_argument("--profile", default="sitl-quad", help="vehicle profile (default sitl-quad)")
    sitl.add_argument("--scenario", default="calm", help="scenario name (calm, wind-moderate) or YAML file")
    sitl.add_argument("--connect", action="append", metavar="CONNECTION",
                      help="a MAVLink link (udpin:/udpout:/tcpin:/tcp:HOST:PORT or a serial device); repeatable; "
                           "default udpout:127.0.0.1:14540 and udpout:127.0.0.1:14550. ardrone:HOST:AT_PORT:NAVDATA_PORT "
                           "serves a simulated AR.Drone 2.0 on its own protocol instead (UDP AT commands and navdata, "
                           "docs/sitl.md), e.g. ardrone:127.0.0.1:5556:5554; pelican:LINK a simulated AscTec "
                           "AutoPilot on a new pseudo-terminal, LINK a symbolic link to it (pelican: alone: none)")
    sitl.add_argument("--vehicle", choices=["mavlink", "ardrone2", "pelican"], default="mavlink",
                      help="what the simulator is when no --connect says: a MAVLink autopilot (default), the AR.Drone "
                           "2.0 on its own protocol (ardrone:127.0.0.1:5556:5554), or an AscTec Pelican's AutoPilot "
                           "on its serial protocol, on a pseudo-terminal whose path is printed (docs/sitl.md)")
    sitl.add_argument("--speedup", type=_positive(float),
                      help="simulated seconds per wall second (default 1); with --lockstep, the most it may go "
                           "(default: as fast as both processes can go)")
    sitl.add_argument("--truth", metavar="CSV", help="write ground truth here (one row per 10 ms tick)")
    sitl.add_argument("--duration", type=_positive(float), help="stop after this many simulated seconds")
    sitl.add_argument("--camera", metavar="tcpin:HOST:PORT",
                      help="also render the down-facing camera and serve its frames over TCP (docs/sitl.md)")
    sitl.add_argument("--autopilot", choices=["px4", "ardupilot"],
                      help="override the profile's sim.autopilot: PX4 1.14.3 or ArduCopter 4.7 as recorded")
    sitl.add_argument("--lockstep", metavar="tcpin:HOST:PORT",
                      help="step in lockstep with one companion (companion run --lockstep tcp:HOST:PORT) instead of "
                           "pacing at --speedup: simulated time waits for it, as fast as both can go or at most "
                           "--speedup (docs/sitl.md)")
    sitl.set_defaults(func=_cmd_sitl)

    run = sub.add_parser(
        "run", help="fly a mission against a MAVLink autopilot (a vehicle, or the SITL)",
        description="The onboard service: connect to the autopilot, take off to the first waypoint's height, "
                    "fly the mission in trajectory mode on odometry (the autopilot's own velocity, or its "
                    "position estimate too, or the camera's flow; the rangefinder or the autopilot's height "
                    "relative to the ground; attitude), hold, land. It prints what each quantity is measured "
                    "from and refuses to take off, with the autopilot's own answers, when attitude, altitude or "
                    "horizontal motion is missing; in flight the same loss ends the flight. Meanwhile ground stations reach component 191 on the "
                    "--gcs links and the autopilot link: mission upload/download, parameters, commands "
                    "(docs/ground-station.md); --wait-for-start waits on the ground for MISSION_START and "
                    "--then hover keeps the vehicle hovering for the next command. Writes a log directory "
                    "(companion report reads it). Ctrl-C or SIGTERM lands the vehicle (--on-stop hold hands it "
                    "over to the autopilot's own position hold instead).")
    run.add_argument("--connect", help="MAVLink connection, e.g. mavlink:udpin:0.0.0.0:14540, "
                                       "mavlink:/dev/ttyAMA0:921600 (default: the profile's driver_uri)")
    run.add_argument("--mission", help="mission file (YAML, .plan, .waypoints) or shipped mission name; default: the "
                                       "mission stored in --state-dir by the last upload")
    run.add_argument("--camera", metavar="SOURCE",
                     help="down-facing camera for --odometry flow: tcp:HOST:PORT (the SITL's --camera stream), "
                          "v4l2:/dev/video0, video:FILE, cv:URL-or-GStreamer-pipeline, dir:PATH (docs/flow.md)")
    run.add_argument("--on-stop", choices=["land", "hold", "hover"],
                     help="what a stop request (Ctrl-C, SIGTERM) does: land, or hold (hand the vehicle over to the "
                          "autopilot's own position hold; 'hover' is its former name); default: the profile's "
                          "integrity.on_stop_requested (land in every shipped profile)")
    run.add_argument("--lockstep", metavar="tcp:HOST:PORT",
                     help="simulation only: take the clock from a SITL started with --lockstep tcpin:HOST:PORT "
                          "(--speedup is then unused)")
    _add_flight_arguments(run, "sitl-quad")
    _add_service_arguments(run)
    run.set_defaults(func=_cmd_run)

    demo = sub.add_parser(
        "demo", help="fly a mission in the SITL (two processes over MAVLink/UDP), land, print the metrics",
        description="Starts 'companion sitl' as a second process on a free UDP port, flies the mission with "
                    "the companion over MAVLink, lands, then prints the Table 1 metrics against the estimate "
                    "and against ground truth and writes the plots into the log directory. By default the two "
                    "processes step in lockstep (a TCP side channel): simulated time waits for the companion, so "
                    "the flight is the same for the same seed on any machine, and as fast as both can go.")
    demo.add_argument("--mission", default="square", help="square, hexagon, octagon, or a mission file (default square)")
    demo.add_argument("--scenario", default="calm", help="SITL scenario (default calm)")
    demo.add_argument("--autopilot", choices=["px4", "ardupilot"],
                      help="simulate this autopilot instead of the profile's sim.autopilot (the driver adapts)")
    demo.add_argument("--vehicle", choices=["mavlink", "ardrone2", "pelican"], default="mavlink",
                      help="mavlink: the SITL behind a MAVLink autopilot (default); ardrone2: the simulated AR.Drone "
                           "2.0 speaking its own protocol (AT commands, navdata), flown through the AR.Drone driver "
                           "(in lockstep too, unless --no-lockstep); pelican: a simulated AscTec AutoPilot on a "
                           "pseudo-terminal, flown through the Pelican driver's serial code on the camera's flow "
                           "(use --profile pelican; lockstep only)")
    demo.add_argument("--no-lockstep", dest="lockstep", action="store_false",
                      help="pace both processes at --speedup on the wall clock instead of stepping them in lockstep "
                           "(the default: as fast as they can go, the same flight for the same seed)")
    _add_flight_arguments(demo, "sitl-quad", default_speedup=None,
                          speedup_help="with --no-lockstep: simulated seconds per wall second for both processes "
                                       "(default 5; 10 is sustained on 2 cores); in lockstep: the most they may go "
                                       "(default: as fast as they can go; e.g. 1 to watch a flight in real time)")
    _add_service_arguments(demo)
    demo.set_defaults(func=_cmd_demo)

    mission = sub.add_parser(
        "mission", help="upload, download, clear or show a mission (MAVLink mission protocol, component 191)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Missions on the companion. FILE is the project's YAML, a QGroundControl .plan or a QGC WPL 110 "
                    ".waypoints file, in a local frame (no GPS). 'upload' validates FILE here and sends it; the "
                    "companion checks it again (geofence, altitude band) and keeps its current mission unless the "
                    "whole upload is valid. 'download' prints the companion's mission and writes it to FILE if given "
                    "(format from the extension). 'show' prints a file, converts it (--write) and plots it (--plot).",
        epilog="examples:\n"
               "  companion mission upload hexagon --connect udpout:192.168.1.10:14551\n"
               "  companion mission download current.plan\n"
               "  companion mission show my.waypoints --plot my.png --write my.yaml\n"
               "  companion mission clear\n")
    mission.add_argument("action", choices=["upload", "download", "clear", "show"])
    mission.add_argument("file", nargs="?", help="mission file (upload, show; download writes it)")
    mission.add_argument("--plot", metavar="PNG", help="show: plot the planned path and speed")
    mission.add_argument("--write", metavar="FILE", help="show: write the mission in the format of FILE's extension")
    mission.add_argument("--profile", default="sitl-quad", help="show --plot: the profile to plan with (default sitl-quad)")
    _add_client_arguments(mission)
    mission.set_defaults(func=_cmd_mission)

    param = sub.add_parser(
        "param", help="list, get or set the companion's parameters (MAVLink parameter protocol)",
        description="The envelope parameters (V_AT_MAX, V_CT_MAX, R_CONF, A_XY_MAX, ...; docs/missions.md) over "
                    "PARAM_REQUEST_LIST / PARAM_REQUEST_READ / PARAM_SET. A value the profile's rules reject is "
                    "refused with the reason and the old value stays; an accepted one is stored and applied at "
                    "the next control cycle (the route is re-planned).")
    param.add_argument("action", choices=["list", "get", "set"])
    param.add_argument("name", nargs="?", help="parameter name (get, set)")
    param.add_argument("value", nargs="?", help="new value (set)")
    _add_client_arguments(param)
    param.set_defaults(func=_cmd_param)

    command = sub.add_parser(
        "command", help="send a command to the companion: start, pause, continue, land, rtl, speed, goto",
        description="start [ITEM]: fly the mission (from ITEM; takes off if waiting on the ground); pause: hover; "
                    "continue: resume the route; land; rtl: fly to the take-off point and land; speed [M/S]: cap "
                    "the speed (no value: back to the envelope); goto NORTH EAST DOWN: position mode at that "
                    "point (local NED metres from the take-off point, DOWN negative above it). Exit 1 with the "
                    "companion's reason if refused.")
    command.add_argument("action", choices=["start", "pause", "continue", "land", "rtl", "speed", "goto"])
    command.add_argument("values", nargs="*", help="start: first item; speed: m/s; goto: north east down")
    _add_client_arguments(command)
    command.set_defaults(func=_cmd_command)

    flow = sub.add_parser(
        "flow", help="optical flow offline: recorded frames + attitude/gyro/height -> velocities, errors, plots",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Runs the flight's optical-flow estimator over recorded frames, with the attitude, gyro rates "
                    "and height of each frame from a log, and writes per-frame velocity, quality, inliers and "
                    "timing (CSV), statistics (JSON) and, with ground truth, the error per quality band and plots "
                    "(docs/flow.md).",
        epilog="examples:\n"
               "  companion demo --odometry flow --record-frames --log-dir /tmp/f\n"
               "  companion flow /tmp/f                      # reproduces the flight's samples, errors against truth.csv\n"
               "  companion flow dir:frames/ --motion motion.csv --truth truth.csv --profile ardrone2\n"
               "  companion flow video:bottom.mp4 --motion flight.tlog --profile pelican\n"
               "  nc 192.168.1.1 5555 > bottom.pave   # an AR.Drone 2.0's video, as it streams it\n"
               "  companion flow pave:bottom.pave --motion motion.csv --profile ardrone2\n\n"
               "motion CSV columns: t_s, roll_rad, pitch_rad, p_rad_s, q_rad_s, r_rad_s, height_m (on the frames' "
               "time base)\ntruth CSV columns: t_s, forward_m_s, right_m_s, or the SITL's truth.csv")
    flow.add_argument("source", help="a flight log directory flown with --record-frames, dir:PATH (images: capture "
                                     "times from timestamps.csv, the file names or --rate), video:FILE, or pave:FILE "
                                     "(a capture of an AR.Drone 2.0's video port: PaVE frames of H.264 or MPEG-4, "
                                     "capture times from their PaVE timestamps, the drone's clock)")
    flow.add_argument("--motion", metavar="FILE",
                      help="attitude, gyro and height per frame: a flight log's flow.csv (as flown), a motion CSV "
                           "or a MAVLink .tlog (ATTITUDE, DISTANCE_SENSOR or LOCAL_POSITION_NED); default: the log's")
    flow.add_argument("--truth", metavar="FILE", help="ground truth velocity (default: the log's truth.csv, if any)")
    flow.add_argument("--profile", help="camera and flow settings (default: the log's profile, else sitl-quad)")
    flow.add_argument("--rate", type=_positive(float), metavar="HZ",
                      help="frame rate for images with no capture times (and videos whose container has none)")
    flow.add_argument("--out", metavar="CSV", help="per-frame output (default LOGDIR/flow_replay.csv or "
                                                   "./flow_replay.csv); statistics and plot beside it (.json, .png)")
    flow.add_argument("--no-plots", "--no-plot", dest="no_plot", action="store_true", help="no PNG")
    flow.set_defaults(func=_cmd_flow)

    keygen = sub.add_parser(
        "keygen", help="write the MAVLink 2 signing key for ground-station links (docs/security.md)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Writes a random passphrase to STATE_DIR/signing.key (mode 0600) and prints it once, with how "
                    "to give it to MAVProxy and QGroundControl. From then on 'companion run' requires every frame on "
                    "its --gcs links to be signed with it (--gcs-signing auto), signs what it sends there, and "
                    "'companion mission/param/command' on this machine sign with it too. The key is the SHA-256 "
                    "of the passphrase, as MAVProxy and QGroundControl derive it.",
        epilog="examples:\n"
               "  companion keygen                      # on the vehicle: a new key, its passphrase printed\n"
               "  echo PASSPHRASE | companion keygen --passphrase-stdin   # on the laptop: the same key\n"
               "  mavproxy.py --master udpout:VEHICLE:14551  then: signing key PASSPHRASE\n")
    keygen.add_argument("--state-dir", help="where the key goes (default ~/.local/state/companion)")
    keygen.add_argument("--key", metavar="PATH", help="write the key file here instead")
    keygen.add_argument("--passphrase-stdin", action="store_true",
                        help="read the passphrase (ASCII, one line) from stdin instead of drawing a random one")
    keygen.add_argument("--force", action="store_true", help="replace an existing key")
    keygen.set_defaults(func=_cmd_keygen)

    report = sub.add_parser("report", help="Table 1 metrics and plots of a flight log directory",
                            description="Reads LOGDIR (flight.csv, meta.json, truth.csv when simulated) and "
                                        "prints d_mean, d_max, v_mean, v_max, leg length and duration against the "
                                        "estimate and ground truth; writes summary.json and PNG plots.")
    report.add_argument("logdir", help="a flight log directory")
    report.add_argument("--plots", metavar="DIR", help="write the plots here (default LOGDIR)")
    report.add_argument("--no-plots", action="store_true", help="metrics only")
    report.add_argument("--run", type=int, help="report only this mission run (0, 1, ...: each MISSION_START, "
                                                "listed in runs.jsonl); default every run flown, each in "
                                                "LOGDIR/run-N when there are several")
    report.set_defaults(func=_cmd_report)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("matplotlib").setLevel(logging.WARNING)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"companion {args.command}: rejected input:\n{exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:  # output piped into head or less and closed early
        return EXIT_OK
    except OSError as exc:
        print(f"companion {args.command}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())

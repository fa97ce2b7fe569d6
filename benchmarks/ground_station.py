"""Ground-station protocol timings, and a mission switched in flight.

    python benchmarks/ground_station.py [--sizes 10 100 500] [--no-flight]

1. Protocol (the vehicle on the ground: ``companion demo --wait-for-start --gcs``, SITL behind it, all over
   UDP loopback): for missions of N waypoints, the wall time of an upload and of a download with the
   project's client (one item per request/answer round trip, as the protocol goes), and the median
   round trip of PARAM_SET -> PARAM_VALUE over 20 sets.
2. Flight (``companion demo --mission square --laps 1 --then hover --gcs``, sitl-quad, calm, --speedup 3):
   the square is flown, then while hovering a new 8 x 6 m route is uploaded with V_AT_MAX 0.8 and
   A_XY_MAX 0.6 and started. Reported per mission run against ground truth: d_mean, d_max, v_mean, v_max,
   and the time from MISSION_START to the new route's trajectory mode.
Writes benchmarks/out/ground_station.json.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import OUT_DIR, write_result  # noqa: E402

from companion.flight import free_port, stop_process  # noqa: E402
from companion.logs import last_phase  # noqa: E402
from companion.mission.client import GroundClient  # noqa: E402
from companion.mission.items import mission_to_items  # noqa: E402
from companion.mission.mission_file import mission_from_data  # noqa: E402
from companion.report import analyse  # noqa: E402
from drivers.mavlink.conventions import mavlink  # noqa: E402

ENV = dict(os.environ, PYTHONUNBUFFERED="1")


def wait_phase(log_dir: Path, want: str, timeout_s: float, proc) -> float:
    t0 = time.monotonic()
    while last_phase(log_dir) != want:
        if proc.poll() is not None or time.monotonic() - t0 > timeout_s:
            raise RuntimeError(f"never reached {want} (now {last_phase(log_dir)}); see {log_dir}/events.log")
        time.sleep(0.05)
    return time.monotonic() - t0


def grid_mission(n: int):
    side = math.ceil(math.sqrt(n))
    points = [[float(i // side), float(i % side if (i // side) % 2 == 0 else side - 1 - i % side), -2.0]
              for i in range(n)]
    return mission_from_data({"mission_version": 1, "name": f"grid{n}", "waypoints": points}, "benchmark")


def start_demo(log_dir: Path, gcs_port: int, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "companion.cli", "demo", "--gcs", f"udpin:127.0.0.1:{gcs_port}",
                             "--log-dir", str(log_dir), *args], env=ENV, stdout=subprocess.DEVNULL,
                            stderr=subprocess.STDOUT)


async def protocol(gcs: str, sizes: list[int]) -> dict:
    out = {"uploads": []}
    async with GroundClient(gcs) as client:
        for n in sizes:
            items = mission_to_items(grid_mission(n))
            t0 = time.perf_counter()
            await client.upload(items)
            up = time.perf_counter() - t0
            t0 = time.perf_counter()
            back = await client.download()
            down = time.perf_counter() - t0
            assert len(back) == n
            out["uploads"].append({"waypoints": n, "upload_s": round(up, 4), "download_s": round(down, 4),
                                   "upload_items_per_s": round(n / up, 1), "download_items_per_s": round(n / down, 1)})
            print(f"{n:6d} waypoints: upload {up * 1000:8.1f} ms ({n / up:7.0f} items/s), "
                  f"download {down * 1000:8.1f} ms ({n / down:7.0f} items/s)")
        rtts = []
        for k in range(20):
            t0 = time.perf_counter()
            await client.param_set("V_AT_MAX", 1.0 + 0.01 * k)
            rtts.append(time.perf_counter() - t0)
        out["param_set_rtt_median_ms"] = round(1000 * statistics.median(rtts), 2)
        print(f"PARAM_SET -> PARAM_VALUE median {out['param_set_rtt_median_ms']} ms")
    return out


async def switch(gcs: str, log_dir: Path, proc) -> float:
    slow = mission_from_data({"mission_version": 1, "name": "slow", "waypoints": [[0, 0, -2], [8, 0, -2], [8, 6, -3],
                                                                                [0, 6, -2]]}, "benchmark")
    async with GroundClient(gcs) as client:
        await client.upload(mission_to_items(slow))
        await client.param_set("V_AT_MAX", 0.8)
        await client.param_set("A_XY_MAX", 0.6)
        await client.command(mavlink.MAV_CMD_MISSION_START, 0)
        t0 = time.monotonic()
    wait_phase(log_dir, "trajectory", 60, proc)
    return time.monotonic() - t0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 100, 500])
    parser.add_argument("--no-flight", action="store_true")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    result = {}
    root = OUT_DIR / "ground_station"
    root.mkdir(parents=True, exist_ok=True)
    import shutil
    for old in root.glob("state-*"):  # stored parameters from an earlier run would change this one's profile
        shutil.rmtree(old)

    gcs_port = free_port()
    log_dir = root / f"protocol-{time.strftime('%H%M%S')}"
    proc = start_demo(log_dir, gcs_port, "--wait-for-start", "--state-dir", str(root / "state-protocol"))
    try:
        time.sleep(4.0)
        wait_phase(log_dir, "waiting", 30, proc)
        result["protocol"] = asyncio.run(protocol(f"udpout:127.0.0.1:{gcs_port}", args.sizes))
    finally:
        stop_process(proc, 60)

    if not args.no_flight:
        gcs_port = free_port()
        log_dir = root / f"switch-{time.strftime('%H%M%S')}"
        proc = start_demo(log_dir, gcs_port, "--mission", "square", "--laps", "1", "--then", "hover", "--speedup", "3",
                          "--state-dir", str(root / "state-switch"))
        try:
            wait_phase(log_dir, "holding", 120, proc)
            start_to_route_s = asyncio.run(switch(f"udpout:127.0.0.1:{gcs_port}", log_dir, proc))
            wait_phase(log_dir, "holding", 120, proc)
        finally:
            stop_process(proc, 60)
        runs = []
        for run in (0, 1):
            report = analyse(log_dir, run)[0]
            runs.append({"run": run, "mission": report.mission, "d_mean_m": round(report.truth.d_mean_m, 3),
                         "d_max_m": round(report.truth.d_max_m, 3), "v_mean_m_s": round(report.truth.v_mean_m_s, 3),
                         "v_max_m_s": round(report.truth.v_max_m_s, 3), "duration_s": round(report.duration_s, 1)})
            print(f"run {run} ({report.mission}): d_mean {report.truth.d_mean_m:.3f} m, d_max {report.truth.d_max_m:.3f} m, "
                  f"v_mean {report.truth.v_mean_m_s:.2f} m/s, v_max {report.truth.v_max_m_s:.2f} m/s (truth)")
        result["switch_flight"] = {"runs": runs, "mission_start_to_trajectory_wall_s": round(start_to_route_s, 2),
                                   "speedup": 3, "log_dir": str(log_dir)}
        print(f"MISSION_START -> trajectory mode on the new route: {start_to_route_s:.2f} s wall (--speedup 3)")
    print(f"written to {write_result('ground_station', result)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Latency in a real-time flight on the camera: frame capture to attitude command, control cycle time, CPU.

    python benchmarks/latency.py [--quick] [--mission square]

The deployment shape: ``companion sitl`` (paced at 1x, rendering the 30 fps down-facing camera) and
``companion run --odometry flow`` as two processes, the camera over TCP and MAVLink over UDP, both on
the wall clock. From the flight log (flight.csv's timing columns, docs/flying.md), over the trajectory:

- capture to command: for each cycle a new flow sample triggered, ``cmd_sent_s - meas_capture_s`` (the
  frame's capture time and the command's send time, both on the companion's clock);
- capture to fuse: ``meas_fused_s - meas_capture_s`` (the frame's processing and the attitude wait);
- cycle time: ``cycle_ms`` (wall time of the cycle's computation), and its lateness;
- the companion process's CPU time over the flight (user + system, from wait4) per wall second, in %
  of one core.

``--quick`` flies the 18 m corridor instead of the square. Writes benchmarks/out/latency.json.
"""

from __future__ import annotations

import argparse
import csv
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import OUT_DIR, fresh_dir, write_result  # noqa: E402

from companion.flight import free_port  # noqa: E402


def percentiles(values, qs=(50, 99)) -> dict:
    a = np.asarray(values, dtype=float)
    if a.size == 0:
        return {f"p{q}": None for q in qs} | {"max": None, "n": 0}
    return {f"p{q}": float(np.percentile(a, q)) for q in qs} | {"max": float(a.max()), "n": int(a.size)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="the corridor instead of the square")
    parser.add_argument("--mission", help="mission to fly (default square; corridor with --quick)")
    parser.add_argument("--profile", default="sitl-quad")
    args = parser.parse_args()
    mission = args.mission or ("corridor" if args.quick else "square")
    log_dir = fresh_dir(OUT_DIR / "latency" / mission)
    port, camera_port = free_port(), free_port(socket.SOCK_STREAM)
    cli = [sys.executable, "-m", "companion.cli"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    sitl = subprocess.Popen(cli + ["sitl", "--profile", args.profile, "--connect", f"udpout:127.0.0.1:{port}",
                                   "--camera", f"tcpin:127.0.0.1:{camera_port}", "--truth", str(log_dir / "truth.csv")],
                            stdout=subprocess.DEVNULL, stderr=open(log_dir / "sitl.log", "w"), env=env)
    try:
        time.sleep(1.0)   # the SITL's camera server up before the companion connects
        wall0 = time.monotonic()
        run = subprocess.Popen(cli + ["run", "--profile", args.profile, "--connect", f"mavlink:udpin:127.0.0.1:{port}",
                                      "--odometry", "flow", "--camera", f"tcp:127.0.0.1:{camera_port}",
                                      *(["--laps", "1"] if mission == "square" else []), "--mission", mission, "--log-dir", str(log_dir), "--state-dir",
                                      str(log_dir / "state")], stdout=subprocess.DEVNULL,
                               stderr=open(log_dir / "run.log", "w"), env=env)
        _, status, usage = os.wait4(run.pid, 0)
        run.returncode = os.waitstatus_to_exitcode(status)
        wall_s = time.monotonic() - wall0
    finally:
        sitl.terminate()
        sitl.wait(10)
    with open(log_dir / "flight.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["phase"] == "trajectory"]
    flow = [r for r in rows if r["trigger"] == "measurement" and r["meas_source"] == "flow" and r["cmd_sent_s"]]
    to_command = [1e3 * (float(r["cmd_sent_s"]) - float(r["meas_capture_s"])) for r in flow]
    to_fuse = [1e3 * (float(r["meas_fused_s"]) - float(r["meas_capture_s"])) for r in flow]
    cycle = [float(r["cycle_ms"]) for r in rows if r["cycle_ms"]]
    lateness = [float(r["lateness_ms"]) for r in rows if r["lateness_ms"]]
    cpu_pct = 100.0 * (usage.ru_utime + usage.ru_stime) / wall_s
    result = {"mission": mission, "profile": args.profile, "completed": run.returncode == 0, "wall_s": wall_s,
              "cycles": len(rows), "flow_triggered_cycles": len(flow),
              "capture_to_command_ms": percentiles(to_command), "capture_to_fuse_ms": percentiles(to_fuse),
              "cycle_ms": percentiles(cycle), "lateness_ms": percentiles(lateness),
              "companion_cpu_pct_of_one_core": cpu_pct, "log_dir": str(log_dir)}
    for name in ("capture_to_command_ms", "capture_to_fuse_ms", "cycle_ms", "lateness_ms"):
        p = result[name]
        print(f"{name:24} p50 {p['p50']:7.2f}  p99 {p['p99']:7.2f}  max {p['max']:7.2f}  (n {p['n']})")
    print(f"companion CPU {cpu_pct:.1f} % of one core over {wall_s:.0f} s; flight completed: {result['completed']}")
    print(f"written {write_result('latency', result)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

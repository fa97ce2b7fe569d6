"""Helpers shared by the benchmarks: where results go and how they are written."""

from __future__ import annotations

import json
import os
import platform
import shutil
import time
from pathlib import Path

OUT_DIR = Path(__file__).resolve().parent / "out"


def write_result(name: str, data: dict) -> Path:
    OUT_DIR.mkdir(exist_ok=True)
    data = {"benchmark": name, "when_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "machine": f"{platform.machine()} {platform.python_implementation()} {platform.python_version()}",
            "cpus": os.cpu_count(), **data}
    path = OUT_DIR / f"{name}.json"
    path.write_text(json.dumps(data, indent=2) + "\n")
    return path


def fresh_dir(path: Path) -> Path:
    """An empty directory at ``path`` (a previous run's flight log, state directory included, removed)."""
    if path.exists():
        shutil.rmtree(path)
    path.mkdir(parents=True)
    return path

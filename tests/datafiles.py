"""The vendored test data (tests/data/, provenance in its README): paths, decompressed once and checked.

``data_file("ardupilot-copter-sitl/arducopter-gps.tlog")`` returns a readable path to the
uncompressed file: the file itself if it is stored uncompressed, else its ``.xz`` copy decompressed
into a cache directory (``$COMPANION_DATA_CACHE``, else one temporary directory per process),
verified against the SHA-256 of the original.
"""

from __future__ import annotations

import hashlib
import lzma
import os
import tempfile
from pathlib import Path

DATA = Path(__file__).resolve().parent / "data"

# sha256 of the original (uncompressed) files, as listed in tests/data/README.md
SHA256 = {
    "mavwork-flight-2013-01-04/PreTest01.txt": "b3f988b1b2dc53c98b27ac22a516b106a968a4fe97654c47790071d1b14ba097",
    "ardupilot-copter-sitl/arducopter-gps.tlog": "1fcf85a9a69c4d3436427c486c16b0352d85f25c02f531691d55dc3a8c5755c0",
    "ardupilot-copter-sitl/arducopter-nogps-flow.tlog":
        "8ac5b0bff2e79c864ada922dd0791dee8641e3eb03b98cc67d4c7f25011e11e1",
    "px4-sih-sitl/px4-sih.tlog": "8e4203b453f2e3eb5ae614d2a8a14a8e7099b1460f099c3324a8573f2cfead7c",
    "px4-sih-sitl/px4-sih.events.json": "5c8104ae8a924f91d9b80a5b3888f8c78d0c0977c88a5bc3273f42cba177bb07",
}

_cache: Path | None = None


def _cache_dir() -> Path:
    global _cache
    if _cache is None:
        configured = os.environ.get("COMPANION_DATA_CACHE")
        _cache = Path(configured) if configured else Path(tempfile.mkdtemp(prefix="companion-data-"))
        _cache.mkdir(parents=True, exist_ok=True)
    return _cache


def data_file(name: str) -> Path:
    """Path of the vendored file ``name`` (relative to tests/data), decompressed if stored as ``.xz``."""
    plain = DATA / name
    if plain.exists():
        return plain
    packed = DATA / (name + ".xz")
    if not packed.exists():
        raise FileNotFoundError(f"test data {name!r} is not in {DATA} (nor as {packed.name})")
    target = _cache_dir() / name
    if not target.exists():
        data = lzma.decompress(packed.read_bytes())
        expected = SHA256.get(name)
        if expected is not None and hashlib.sha256(data).hexdigest() != expected:
            raise ValueError(f"{packed}: decompressed content does not match the sha256 in tests/data/README.md")
        target.parent.mkdir(parents=True, exist_ok=True)
        partial = target.with_name(target.name + f".{os.getpid()}.part")
        partial.write_bytes(data)
        os.replace(partial, target)
    return target

"""What MAVLink 2 signing costs per message on a ground-station link, sending and receiving.

    python benchmarks/signing.py [--quick]

Sending: packing a message (PARAM_VALUE, what a parameter download is made of, and HEARTBEAT) with pymavlink,
unsigned and signed (its SHA-256 over the frame). Receiving: parsing the frame with pymavlink, and on a signing
link also the companion's check (drivers/mavlink/signing.py: SHA-256, constant-time compare, the stream's
timestamp). Median of repeated batches (after a warm-up pass), microseconds per message. Writes benchmarks/out/signing.json.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import write_result  # noqa: E402

from drivers.mavlink.conventions import mavlink  # noqa: E402
from drivers.mavlink.signing import LinkSigning, SigningConfig, passphrase_key, timestamp_now  # noqa: E402

KEY = passphrase_key("benchmark-passphrase")


def _sender(signed: bool) -> mavlink.MAVLink:
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    if signed:
        mav.signing.secret_key, mav.signing.sign_outgoing = KEY, True
        mav.signing.timestamp = timestamp_now()
    return mav


def _messages():
    return {"PARAM_VALUE": lambda: mavlink.MAVLink_param_value_message(b"V_AT_MAX", 2.0, mavlink.MAV_PARAM_TYPE_REAL32,
                                                                         60, 12),
            "HEARTBEAT": lambda: mavlink.MAVLink_heartbeat_message(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID,
                                                                     0, 0, 0, 3)}


def _us_per_call(fn, count: int, repeats: int) -> float:
    batches = []
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(count):
            fn()
        batches.append((time.perf_counter() - start) / count * 1e6)
    return statistics.median(batches)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = parser.parse_args()
    count, repeats = (500, 5) if args.quick else (3000, 9)
    results = {}
    for name, make in [*_messages().items()] * 2:   # twice: the first pass warms up, the second is kept
        msg = make()
        row = {}
        for signed in (False, True):
            mav = _sender(signed)
            label = "signed" if signed else "unsigned"
            row[f"pack_{label}_us"] = round(_us_per_call(lambda: msg.pack(mav), count, repeats), 2)
            frames = [msg.pack(mav) for _ in range(count)]
            parser_mav = mavlink.MAVLink(None)
            it = iter(frames * repeats)
            row[f"parse_{label}_us"] = round(_us_per_call(lambda: parser_mav.parse_buffer(next(it)), count, repeats), 2)
            if signed:
                checker = LinkSigning(SigningConfig(KEY), mavlink.MAVLink(None, srcSystem=255, srcComponent=190))
                parsed = [mavlink.MAVLink(None).parse_buffer(f)[0] for f in frames]
                batches = []
                for _ in range(repeats):
                    checker.streams.clear()   # a fresh stream each batch: the timestamps rise within it
                    start = time.perf_counter()
                    for m in parsed:
                        checker.check(m)
                    batches.append((time.perf_counter() - start) / len(parsed) * 1e6)
                row["check_us"] = round(statistics.median(batches), 2)
                assert checker.dropped.total() == 0, checker.dropped
        row["send_overhead_us"] = round(row["pack_signed_us"] - row["pack_unsigned_us"], 2)
        row["receive_overhead_us"] = round(row["parse_signed_us"] + row["check_us"] - row["parse_unsigned_us"], 2)
        results[name] = row
        print(f"{name:12} pack {row['pack_unsigned_us']:6.2f} -> {row['pack_signed_us']:6.2f} us signed; "
              f"parse {row['parse_unsigned_us']:6.2f} -> {row['parse_signed_us']:6.2f} us + check {row['check_us']:5.2f} us"
              f"  (overhead: send {row['send_overhead_us']:.2f} us, receive {row['receive_overhead_us']:.2f} us)")
    path = write_result("signing", {"messages": results, "count": count, "repeats": repeats})
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

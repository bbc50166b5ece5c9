#!/usr/bin/env python3
"""Opens an .mf4 that `bench log --format mf4` wrote, with asammdf and python-can.

Usage: mdf_check.py FILE.mf4 EXPECTED.json
EXPECTED: {"channels": [[name, unit], ...], "samples": N, "can_frames": M}
Exit 3 when asammdf is not importable; 1 on any mismatch.
"""
import json
import sys

try:
    from asammdf import MDF
except ImportError as e:  # pragma: no cover
    print(f"asammdf not importable: {e}", file=sys.stderr)
    sys.exit(3)

path, expected_path = sys.argv[1], sys.argv[2]
expected = json.load(open(expected_path))
mdf = MDF(path)
errors = []
for name, unit in expected["channels"]:
    try:
        sig = mdf.get(name, group=0)
    except Exception as e:  # noqa: BLE001
        errors.append(f"channel {name}: {e}")
        continue
    if sig.unit != unit:
        errors.append(f"channel {name}: unit {sig.unit!r}, expected {unit!r}")
    if len(sig.samples) != expected["samples"]:
        errors.append(f"channel {name}: {len(sig.samples)} samples, expected {expected['samples']}")
master = mdf.get_master(0)
if len(master) != expected["samples"]:
    errors.append(f"time master: {len(master)} samples")
elif len(master) > 1 and not (master[1:] > master[:-1]).all():
    errors.append("time master is not increasing")

frames = expected.get("can_frames", 0)
if frames:
    import can

    msgs = list(can.MF4Reader(path))
    if len(msgs) != frames:
        errors.append(f"python-can MF4Reader read {len(msgs)} CAN frames, expected {frames}")
    elif expected.get("first_can"):
        first = expected["first_can"]
        m = msgs[0]
        if m.arbitration_id != first["id"] or list(m.data) != first["data"]:
            errors.append(f"first frame {m} != {first}")
        if m.is_rx != (first["dir"] == 0):
            errors.append(f"first frame direction {m.is_rx}")
if errors:
    print("\n".join(errors), file=sys.stderr)
    sys.exit(1)
print(f"asammdf read {len(expected['channels'])} channels x {expected['samples']} samples; "
      f"python-can read {frames} CAN frames")

#!/usr/bin/env python3
"""Decodes the CAN frames of an .mf4 written by `bench log --format mf4` with python-can's
MF4Reader and python-cantools against the project's DBC.

Usage: mf4_cantools_check.py FILE.mf4 DBC EXPECTED_FRAMES
Checks, exit 1 on any problem: python-can reads EXPECTED_FRAMES frames; every frame whose
identifier the DBC defines decodes (cantools, strict, with the DBC's length) and at least one
frame of each of the five nodes' messages is among them; frames of unknown identifiers are
counted and reported (fault injection or babble may make them).
Exit 3 when python-can or cantools is not importable: run .ci/setup.
"""
import sys

try:
    import can
    import cantools
except ImportError as e:  # pragma: no cover
    print(f"python-can or cantools not importable: {e}", file=sys.stderr)
    sys.exit(3)

path, dbc_path, expected = sys.argv[1], sys.argv[2], int(sys.argv[3])
db = cantools.database.load_file(dbc_path, strict=True)
by_id = {m.frame_id: m for m in db.messages}
errors = []
decoded = 0
unknown = 0
senders = set()
n = 0
for msg in can.MF4Reader(path):
    n += 1
    m = by_id.get(msg.arbitration_id)
    if m is None:
        unknown += 1
        continue
    if len(msg.data) != m.length:
        errors.append(f"frame {n} {m.name}: {len(msg.data)} bytes, the DBC says {m.length}")
        continue
    try:
        m.decode(bytes(msg.data), decode_choices=False, scaling=True)
    except Exception as e:  # noqa: BLE001
        errors.append(f"frame {n} {m.name}: {e}")
        continue
    decoded += 1
    senders.update(m.senders)
if n != expected:
    errors.append(f"python-can read {n} frames, expected {expected}")
if decoded == 0:
    errors.append("no frame decoded")
for node in ["PLANT", "HCU", "MCU", "ECU", "BMS"]:
    if node not in senders:
        errors.append(f"no frame sent by {node} decoded")
if errors:
    print("\n".join(errors[:20]), file=sys.stderr)
    sys.exit(1)
print(f"cantools decoded {decoded} of {n} frames ({unknown} of unknown identifiers)")

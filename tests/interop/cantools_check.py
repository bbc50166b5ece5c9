#!/usr/bin/env python3
"""Interop check of the bench's DBC and codec against python-cantools.

Usage: cantools_check.py CASES.json

CASES.json (written by tests/tests/issue_4_cantools.rs):
  {"dbc": "path/to/minibus.dbc",
   "frames": [{"message": "HCU_MotorCmd", "id": 272, "data": [..8 bytes..],
               "signals": {"MotorTorqueCmd": 12.3, ...}, "resolution": {"MotorTorqueCmd": 0.1},
               "protected": true}]}

Checks, failing with exit code 1 on the first problem:
  * the DBC loads with strict=True and cantools logs no warning while loading;
  * every frame decodes to the physical values the bench encoded (within half a resolution);
  * cantools encodes the same values to the same bytes the bench sent;
  * protected frames carry the CRC-8 SAE J1850 checksum (id folded in) computed independently here.
Exit code 3 means cantools is not installed: run .ci/setup.
"""

import json
import logging
import sys
import warnings

try:
    import cantools
except ImportError:
    print("cantools is not importable: run .ci/setup (python3 -m pip install cantools)", file=sys.stderr)
    sys.exit(3)


class _Collect(logging.Handler):
    def __init__(self):
        super().__init__(level=logging.WARNING)
        self.records = []

    def emit(self, record):
        self.records.append(record)


def crc8_j1850(data):
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def fail(msg):
    print(f"FAIL: {msg}", file=sys.stderr)
    sys.exit(1)


def main():
    with open(sys.argv[1], encoding="utf-8") as f:
        cases = json.load(f)

    collector = _Collect()
    logging.getLogger().addHandler(collector)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        db = cantools.database.load_file(cases["dbc"], strict=True)
    problems = [r.getMessage() for r in collector.records] + [str(w.message) for w in caught]
    if problems:
        fail(f"cantools warned while loading the DBC: {problems}")

    if db.dbc is None or db.dbc.attributes["Baudrate"].value != 500000:
        fail("Baudrate attribute is not 500000")
    for msg in db.messages:
        if msg.cycle_time is None:
            fail(f"{msg.name} has no GenMsgCycleTime")

    for case in cases["frames"]:
        msg = db.get_message_by_name(case["message"])
        if msg.frame_id != case["id"]:
            fail(f"{case['message']}: id {msg.frame_id} != {case['id']}")
        data = bytes(case["data"])
        decoded = msg.decode(data, decode_choices=False, scaling=True)
        for name, expected in case["signals"].items():
            tol = case["resolution"][name] / 2 + 1e-9
            if abs(decoded[name] - expected) > tol:
                fail(f"{case['message']}.{name}: cantools {decoded[name]} != bench {expected}")
        encoded = msg.encode(decoded, scaling=True, strict=True, padding=False)
        if encoded != data:
            fail(f"{case['message']}: cantools encodes {encoded.hex()} but the bench sent {data.hex()}")
        if case["protected"]:
            crc = crc8_j1850(bytes([case["id"] & 0xFF, (case["id"] >> 8) & 0xFF]) + data[:7])
            if crc != data[7]:
                fail(f"{case['message']}: checksum {data[7]:#04x}, expected {crc:#04x}")
    print(f"cantools {cantools.__version__}: {len(db.messages)} messages loaded strictly, "
          f"{len(cases['frames'])} bench frames decoded and re-encoded identically")


if __name__ == "__main__":
    main()

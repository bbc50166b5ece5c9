#!/usr/bin/env python3
"""Issue 7's logger benchmark as a paired experiment inside one real-time run.

On a shared host, two separate runs (one with loggers, one without) differ by more than 10 %
from the host's steal time alone, so comparing them says nothing about the loggers. This
driver runs *one* real-time `bench perf --publish` with per-window timing figures
(`--timing-window-ms`) and attaches three loggers (csv, candump, mf4) in alternate phases:
phase 0 none, phase 1 three loggers, phase 2 none, ... Each window of the run is then classed
by what ran during all of it (no logger / three loggers / a transition, left out), so both
classes see the same host over the same stretch of time, interleaved.

Prints one JSON object: per class the windows, ticks, overruns (and per 100,000 ticks), the
median and mean of the windows' wake-up latency p99, the host's steal of the tick's CPU
(`host_steal_pct`, measured by bench perf); the ratio of the two classes with a bootstrap 95 %
interval over phase pairs; the windows grouped by that steal; and every logger's summary (lost
samples). Nothing here asserts a timing; it measures.

    python3 tests/perf/loggers_alternating.py --bench target/release/bench --seconds 1180 \\
        --out /tmp/ab -- --rt-priority 80 --cpu 1 --spin-us 20
"""

import argparse
import json
import os
import random
import signal
import statistics
import subprocess
import sys
import time

FORMATS = [("csv", "csv"), ("candump", "log"), ("mf4", "mf4")]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bench", required=True, help="path of the bench binary")
    ap.add_argument("--seconds", type=float, default=1180.0, help="real-time run length, s")
    ap.add_argument("--phase-s", type=float, default=30.0, help="length of each phase, s")
    ap.add_argument("--window-ms", type=int, default=5000, help="timing window, ms")
    ap.add_argument("--logger-cpu", default="0", help="taskset CPU list for the loggers")
    ap.add_argument("--prefix", default="loggers_ab", help="telemetry service prefix")
    ap.add_argument("--out", required=True, help="directory for the report (and the logs)")
    ap.add_argument("--logs-dir", help="directory for the loggers' files (default: --out; "
                    "e.g. /dev/shm/ab to keep their writes off the disk)")
    ap.add_argument("perf_args", nargs="*", help="more `bench perf` flags, after --")
    a = ap.parse_args()
    os.makedirs(a.out, exist_ok=True)
    logs_dir = a.logs_dir or a.out
    os.makedirs(logs_dir, exist_ok=True)

    perf_cmd = [a.bench, "perf", "--json", "--publish", "--prefix", a.prefix,
                "--rt-seconds", str(a.seconds), "--timing-window-ms", str(a.window_ms),
                *a.perf_args]
    perf_out = open(os.path.join(a.out, "perf.json"), "w")
    perf_err = open(os.path.join(a.out, "perf.stderr"), "w")
    perf = subprocess.Popen(perf_cmd, stdout=perf_out, stderr=perf_err)

    phases = []  # {"loggers": bool, "start_ns", "end_ns"}
    loggers = []  # summaries
    phase = 0
    while perf.poll() is None:
        with_loggers = phase % 2 == 1
        start_ns = time.monotonic_ns()
        procs = []
        if with_loggers:
            for fmt, ext in FORMATS:
                path = os.path.join(logs_dir, f"phase{phase:03}.{ext}")
                procs.append(subprocess.Popen(
                    ["taskset", "-c", a.logger_cpu, a.bench, "log", "--format", fmt,
                     "--out", path, "--prefix", a.prefix],
                    stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True))
        deadline = start_ns + int(a.phase_s * 1e9)
        while time.monotonic_ns() < deadline and perf.poll() is None:
            time.sleep(0.5)
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p, (fmt, _) in zip(procs, FORMATS):
            out, _ = p.communicate(timeout=60)
            summary = json.loads(out) if out.strip() else None
            loggers.append({"phase": phase, "format": fmt, "exit": p.returncode,
                            "summary": summary})
        phases.append({"loggers": with_loggers, "start_ns": start_ns,
                       "end_ns": time.monotonic_ns()})
        phase += 1
    perf_out.close()
    report = json.load(open(os.path.join(a.out, "perf.json")))
    # Each window with `host_steal_pct`: the host's share of the tick's CPU (of all CPUs when
    # the tick is not pinned), measured by bench perf itself.
    windows = report["rt_timing_windows"]
    window_ns = a.window_ms * 1_000_000

    classed = []
    for w in windows:
        t0, t1 = w["start_monotonic_ns"], w["start_monotonic_ns"] + window_ns
        owner = [i for i, p in enumerate(phases) if p["start_ns"] <= t0 and t1 <= p["end_ns"]]
        if not owner:
            continue  # the window spans a phase change
        i = owner[0]
        classed.append({**w, "phase": i, "loggers": phases[i]["loggers"]})

    def summarise(ws):
        ticks = sum(w["ticks_run"] for w in ws)
        overruns = sum(w["overruns"] for w in ws)
        p99 = [w["wake_latency_ns_p99"] / 1000 for w in ws]
        st = [w["host_steal_pct"] for w in ws if w["host_steal_pct"] is not None]
        return {
            "windows": len(ws), "ticks": ticks, "overruns": overruns,
            "overruns_per_100k_ticks": 1e5 * overruns / ticks if ticks else None,
            "wake_p99_us_median": statistics.median(p99) if p99 else None,
            "wake_p99_us_mean": statistics.fmean(p99) if p99 else None,
            "host_steal_pct_mean": statistics.fmean(st) if st else None,
        }

    without = [w for w in classed if not w["loggers"]]
    with_ = [w for w in classed if w["loggers"]]

    # Bootstrap over pairs of phases (a phase without loggers and the one with them after it),
    # which keeps the pairing in time that makes the comparison fair.
    pairs = []
    for i in range(0, len(phases) - 1, 2):
        a_ws = [w for w in classed if w["phase"] == i]
        b_ws = [w for w in classed if w["phase"] == i + 1]
        if a_ws and b_ws:
            pairs.append((a_ws, b_ws))

    def ratios(sample):
        a_ws = [w for p in sample for w in p[0]]
        b_ws = [w for p in sample for w in p[1]]
        sa, sb = summarise(a_ws), summarise(b_ws)
        r_over = (sb["overruns_per_100k_ticks"] / sa["overruns_per_100k_ticks"]
                  if sa["overruns_per_100k_ticks"] else None)
        r_p99 = sb["wake_p99_us_mean"] / sa["wake_p99_us_mean"]
        return r_over, r_p99

    rng = random.Random(7)
    boot = [ratios([rng.choice(pairs) for _ in pairs]) for _ in range(2000)] if pairs else []

    def interval(values):
        values = sorted(v for v in values if v is not None)
        if not values:
            return None
        return [values[int(0.025 * len(values))], values[int(0.975 * len(values)) - 1]]

    # Every window (either class) by the host's steal of the tick's CPU during it: what the
    # run would look like on a host that took nothing.
    key = "host_steal_pct"
    by_steal = {}
    for lo, hi in [(0, 1), (1, 5), (5, 15), (15, 101)]:
        ws = [w for w in classed if w[key] is not None and lo <= w[key] < hi]
        band = summarise(ws)
        band["wake_max_us"] = max((w["wake_latency_ns_max"] / 1000 for w in ws), default=None)
        by_steal[f"{lo}-{hi} %"] = band

    point = ratios(pairs) if pairs else (None, None)
    out = {
        "command": perf_cmd,
        "phase_s": a.phase_s, "window_ms": a.window_ms, "phases": len(phases),
        "phase_pairs": len(pairs),
        "run": {k: report.get(k) for k in ("rt_ticks", "rt_overruns", "rt_wake_latency_us_p99",
                                           "rt_wake_latency_us_max", "rt_publish")},
        "without_loggers": summarise(without),
        "with_three_loggers": summarise(with_),
        "ratio_overruns_per_tick": point[0],
        "ratio_overruns_per_tick_95ci": interval(b[0] for b in boot),
        "ratio_wake_p99_mean": point[1],
        "ratio_wake_p99_mean_95ci": interval(b[1] for b in boot),
        "by_host_steal": by_steal,
        "loggers": loggers,
        "windows": classed,
    }
    with open(os.path.join(a.out, "report.json"), "w") as f:
        json.dump(out, f, indent=1)
    brief = {k: v for k, v in out.items() if k not in ("windows", "loggers")}
    brief["loggers_lost"] = sum(
        ((l["summary"] or {}).get(s) or {}).get("lost") or 0
        for l in loggers for s in ("telemetry", "can", "events"))
    brief["loggers_failed"] = [l for l in loggers if l["exit"] != 0 or not l["summary"]]
    json.dump(brief, sys.stdout, indent=1)
    print()
    return perf.returncode


if __name__ == "__main__":
    sys.exit(main())

"""A second master refused while a run goes on: does the run notice? (issue #21)

N runs alone and N runs during which a second `rig run` is started against the same bus (it
listens, hears the first run's SYNCs, exits 1 before sending anything). Each run against a fresh
`rig emulate`, the README's plain commands (real time), in a private network namespace over
udp_multicast. Prints one row per run (max|e|, rms, lateness p99, what the second master said)
and the median and range of each group: the disturbed runs should lie within the spread of the
runs alone.

    .venv/bin/python -m bench.two_masters [--runs 3] [--duration 40]
"""

from __future__ import annotations

import argparse
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from logs.report import report
from rig.netns import NetNs, network_namespace
from tests.system.rig_processes import ROOT, UDP_CONFIG, rig_argv, start_emulator, stop
from tests.system.test_bus_faults_system import _wait_for_tracking

FIGURES = (("max_abs_error_m", 1e3, "max|e| mm"), ("rms_error_m", 1e3, "rms mm"), ("lateness_p99_s", 1e6, "p99 us"))


def one_run(ns: NetNs, log: Path, duration_s: str, disturb: bool) -> tuple[int, dict, str]:
    """(the run's exit code, its figures from the log, what the second master printed or '')."""
    emulator = start_emulator(ns)
    second = ""
    try:
        first = ns.popen(rig_argv("run", str(UDP_CONFIG), "--log", str(log), "--duration", duration_s),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
        _wait_for_tracking(first)
        if disturb:
            done = ns.run(rig_argv("run", str(UDP_CONFIG), "--no-log", "--quiet", "--duration", "1"), timeout=300,
                          capture_output=True, text=True, cwd=ROOT)
            line = (done.stderr.strip().splitlines() or ["(nothing)"])[-1]
            # A second master that was not refused listened too late (a loaded machine starts Python slowly):
            # the first run's loop had ended. Make --duration longer.
            second = f"exit {done.returncode}: {line}"
        first.communicate(timeout=300)
    finally:
        stop(emulator)
    return first.returncode, report(str(log)) if log.exists() else {}, second


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--duration", default="40", help="seconds per run (room for the second to start on a loaded machine)")
    args = parser.parse_args()
    groups: dict[str, list[dict]] = {"alone": [], "disturbed": []}
    header = f"{'run':<12s}{'exit':>5s}" + "".join(f"{label:>12s}" for _, _, label in FIGURES) + "  second master"
    print(header)
    with tempfile.TemporaryDirectory() as tmp, network_namespace("rig2masters") as ns:
        for i in range(args.runs):
            for name in ("alone", "disturbed"):
                code, figures, second = one_run(ns, Path(tmp) / f"{name}{i}.mcap", args.duration, name == "disturbed")
                groups[name].append(figures)
                values = "".join(f"{figures.get(key, float('nan')) * scale:12.3f}" for key, scale, _ in FIGURES)
                print(f"{name + ' ' + str(i + 1):<12s}{code:>5d}{values}  {second[:150]}", flush=True)
    print()
    print(f"{'group':<12s}" + "".join(f"{label + ' med [min, max]':>30s}" for _, _, label in FIGURES))
    for name, rows in groups.items():
        cells = []
        for key, scale, _ in FIGURES:
            v = np.array([r.get(key, np.nan) for r in rows], dtype=float) * scale
            cells.append(f"{np.nanmedian(v):10.3f} [{np.nanmin(v):7.3f}, {np.nanmax(v):7.3f}]")
        print(f"{name:<12s}" + "".join(f"{c:>30s}" for c in cells))


if __name__ == "__main__":
    main()

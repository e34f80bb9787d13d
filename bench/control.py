"""Issue #9's table: tracking and holding with modelled sensors, one column per friction compensation.

Every row runs `rig simulate` (1 kHz, configs/emulator-udp.yaml with
simulate.sensors=modelled: 1 um encoder, 200 Pa pressure noise) once per design:
off, paper (Section 6), observer (lumped: d^ a random walk) and obs+coulomb (the
default observer: d^ = Fc^ sign + random walk). Cells: max |error| / RMS (cosine
rows) or the hold figures (move-and-hold rows: max |error| from 0.5 s after the
move to the end of the hold, and in brackets the velocity sign changes beyond the
encoder's noise, 1 count per period, over the whole hold), "trip" when the run
tripped. --timing: the loop records' control_s (estimation + controller + observer).

    .venv/bin/python -m bench.control [--rows cosine|hold|all] [--timing]
"""

from __future__ import annotations

import argparse
import math
import statistics
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

import numpy as np

from rig.config import load_config
from rig.outcome import records_to_columns
from rig.simulate import simulate

CONFIG = ROOT / "configs" / "emulator-udp.yaml"
MODELLED = ["simulate.sensors=modelled", "logging.enabled=false"]
FS45_FC20 = ["plant.friction.static_n=45", "plant.friction.coulomb_n=20"]
MOVE_S, HOLD_S = 1.0, 1.0
MOVE_AND_HOLD = ["trajectory.kind=point_to_point", "trajectory.start_m=-0.5", "trajectory.end_m=-0.2",
                 f"trajectory.duration_s={MOVE_S}", f"trajectory.hold_s={HOLD_S}"]
SETTLE_S = 0.5                 # the hold figures start this long after the move ends
ENCODER_NOISE_MPS = 1e-3       # one 1 um count per 1 ms period: slower "motion" is the encoder's noise

DESIGNS = {
    "off": ["controller.friction_compensation=false"],
    "paper": ["controller.friction_compensation=paper"],
    "observer": ["controller.friction_compensation=observer", "controller.observer.model=lumped"],
    "obs+coulomb": ["controller.friction_compensation=observer", "controller.observer.model=coulomb"],
}

TWO_VALVE = ["plant.valve.layout=two_three_port"]
ROWS: list[tuple[str, str, list[str]]] = [
    ("cosine", "cosine, no friction", []),
    ("cosine", "cosine, Fs 45", ["plant.friction.static_n=45"]),
    ("cosine", "cosine, Fs 45 / Fc 20", FS45_FC20),
    ("cosine", "cosine, Fs 45 / Fc 20, true mass 12 kg", FS45_FC20 + ["emulator.plant.mass_kg=12"]),
    ("cosine", "cosine, Fs 45 / Fc 20, unknown to the model",
     ["emulator.plant.friction.static_n=45", "emulator.plant.friction.coulomb_n=20"]),
    ("cosine", "cosine, eq19, Fs 45 / Fc 20", FS45_FC20 + ["controller.name=eq19"]),
    ("cosine", "cosine, two-valve eq17, Fs 45 / Fc 20", FS45_FC20 + TWO_VALVE + ["controller.name=eq17"]),
    ("cosine", "cosine, two-valve eq20, Fs 45 / Fc 20", FS45_FC20 + TWO_VALVE + ["controller.name=eq20"]),
    ("hold", "move+hold, Fs 45 / Fc 20", MOVE_AND_HOLD + FS45_FC20),
    ("hold", "move+hold, Fs 45 / Fc 20, true mass 12 kg", MOVE_AND_HOLD + FS45_FC20 + ["emulator.plant.mass_kg=12"]),
    ("hold", "move+hold, eq19, Fs 45 / Fc 20", MOVE_AND_HOLD + FS45_FC20 + ["controller.name=eq19"]),
    ("hold", "move+hold, two-valve eq17, Fs 45 / Fc 20", MOVE_AND_HOLD + FS45_FC20 + TWO_VALVE
     + ["controller.name=eq17"]),
    ("hold", "move+hold, two-valve eq20, Fs 45 / Fc 20", MOVE_AND_HOLD + FS45_FC20 + TWO_VALVE
     + ["controller.name=eq20"]),
    ("pid", "pid move+hold, no friction", MOVE_AND_HOLD + ["controller.name=pid"]),
    ("pid", "pid move+hold, true mass 12 kg", MOVE_AND_HOLD + ["controller.name=pid", "emulator.plant.mass_kg=12"]),
    ("pid", "pid move+hold, two-valve", MOVE_AND_HOLD + ["controller.name=pid"] + TWO_VALVE),
    ("pid", "pid move+hold, Fs 45 / Fc 20", MOVE_AND_HOLD + ["controller.name=pid"] + FS45_FC20),
]


@dataclass
class Outcome:
    trip: str | None
    max_error_m: float
    rms_error_m: float
    hold_error_m: float            # max |error| from SETTLE_S after the move to the end (move rows)
    end_error_m: float
    hold_reversals: int            # velocity sign changes beyond the encoder noise during the hold
    control_us: float              # median of the loop records' control_s (estimation + controller + observer)


def run(sets: list[str]) -> Outcome:
    config = load_config(CONFIG, MODELLED + sets)
    outcome = simulate(config)
    return outcome_of(records_to_columns(outcome.result.records), outcome.trip)


def outcome_of(columns: dict[str, np.ndarray], trip: str | None) -> Outcome:
    t = columns["t_s"]
    error = columns["true_position_m"] - columns["theta1_m"]
    velocity = columns["true_velocity_mps"]
    hold = t >= MOVE_S + SETTLE_S
    during = t >= MOVE_S
    moving = velocity[during][np.abs(velocity[during]) > ENCODER_NOISE_MPS]
    reversals = int(np.sum(np.diff(np.sign(moving)) != 0)) if moving.size else 0
    control = columns.get("control_s", np.full(t.shape, np.nan))
    return Outcome(
        trip=trip, max_error_m=float(np.max(np.abs(error))), rms_error_m=float(np.sqrt(np.mean(error**2))),
        hold_error_m=float(np.max(np.abs(error[hold]))) if hold.any() else math.nan,
        end_error_m=float(abs(error[-1])), hold_reversals=reversals,
        control_us=float(np.nanmedian(control)) * 1e6 if np.isfinite(control).any() else math.nan,
    )


def _cell(kind: str, o: Outcome) -> str:
    if o.trip:
        return "trip"
    if kind == "cosine":
        return f"{o.max_error_m * 1e3:6.2f} / {o.rms_error_m * 1e3:5.2f}"
    return f"{o.hold_error_m * 1e3:6.3f} ({o.hold_reversals})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", default="all", help="cosine | hold | pid | all, or a substring of a row")
    parser.add_argument("--designs", default=",".join(DESIGNS), help="comma-separated columns")
    parser.add_argument("--timing", action="store_true", help="also time controller + observer per cycle")
    parser.add_argument("--repeat", type=int, default=5, help="timed runs per design")
    args = parser.parse_args()
    designs = [d for d in args.designs.split(",") if d]
    rows = [r for r in ROWS if args.rows in ("all", r[0]) or args.rows in r[1]]
    print("cosine rows: max |error| / RMS [mm]; hold rows: max |error| from 0.5 s after the move to the end "
          "[mm] (velocity sign changes during the hold)")
    print(f"| case | {' | '.join(designs)} |")
    print("|---|" + "---|" * len(designs))
    for kind, label, sets in rows:
        cells = []
        for design in designs:
            try:
                cells.append(_cell("cosine" if kind == "cosine" else "hold", run(sets + DESIGNS[design])))
            except Exception as exc:   # a refused pair (config error) is a cell, not the end of the table
                cells.append(f"refused: {str(exc)[:40]}")
        print(f"| {label} | {' | '.join(cells)} |", flush=True)
    if args.timing:
        print("\nestimation + controller (+ observer) per cycle, the loop records' control_s "
              "(cosine, Fs 45 / Fc 20; median [us] of each run, runs interleaved, 2 cores shared):")
        samples: dict[str, list[float]] = {d: [] for d in designs}
        for _ in range(args.repeat):
            for design in designs:
                samples[design].append(run(FS45_FC20 + DESIGNS[design]).control_us)
        base = statistics.median(samples["off"]) if "off" in samples else math.nan
        for design in designs:
            median = statistics.median(samples[design])
            print(f"  {design:12s} {median:6.1f} us  ({median / base:4.2f} x off)")

if __name__ == "__main__":
    main()

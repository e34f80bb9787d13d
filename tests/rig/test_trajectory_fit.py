"""A trajectory refused by the soft limits names the --set that fits; pasted, the run goes."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from rig.config import load_config
from rig.simulate import simulate

ROOT = Path(__file__).resolve().parents[2]
PAPER = ROOT / "configs" / "paper.yaml"
LIMITS = "safety.soft_limits_m=[-0.47,0.47]"     # a commissioned rig's, inside the paper's +-0.5 m cosine


def refusal(overrides: list[str]) -> str:
    outcome = simulate(load_config(PAPER, [LIMITS, *overrides]))
    assert outcome.trip is not None and "outside safety.soft_limits_m [-0.47, 0.47]" in outcome.trip, outcome.trip
    return outcome.trip


def pasted(reason: str, after: str) -> list[str]:
    """The --set KEY=VALUE words the reason offers after `after` (up to the next ';')."""
    assert after in reason, reason
    offer = reason.split(after, 1)[1].split(";")[0]
    return re.findall(r"--set (\S+)", offer)


@pytest.mark.parametrize("case, overrides, offer, keys", [
    ("the paper's cosine", [], "the largest amplitude that fits: ", ["trajectory.amplitude_m"]),
    ("a cosine off centre", ["trajectory.offset_m=0.1", "trajectory.amplitude_m=0.4"],
     "the largest amplitude that fits: ", ["trajectory.amplitude_m"]),
    ("a cosine off centre, by its offset", ["trajectory.offset_m=0.1", "trajectory.amplitude_m=0.4"],
     "the nearest offset that fits: ", ["trajectory.offset_m"]),
    ("a quarter sine", ["trajectory.kind=sine", "trajectory.duration_s=1"], "the largest amplitude that fits: ",
     ["trajectory.amplitude_m"]),
    ("a move past the end", ["trajectory.kind=point_to_point", "trajectory.start_m=0", "trajectory.end_m=0.6"],
     "the nearest end that fits: ", ["trajectory.end_m"]),
    ("a move with both ends out", ["trajectory.kind=point_to_point", "trajectory.start_m=-0.6", "trajectory.end_m=0.6"],
     "no single key fixes it (start and end both outside [-0.47, 0.47]); together: ",
     ["trajectory.start_m", "trajectory.end_m"]),
    ("a cosine centred outside", ["trajectory.offset_m=0.6"],
     "no single key fixes it (the offset is outside [-0.47, 0.47] and the amplitude spans more than the limits); "
     "together: ", ["trajectory.offset_m", "trajectory.amplitude_m"]),
    ("a small cosine centred outside", ["trajectory.offset_m=0.6", "trajectory.amplitude_m=0.1"],
     "the nearest offset that fits: ", ["trajectory.offset_m"]),
])
def test_the_offered_set_pasted_runs(case: str, overrides: list[str], offer: str, keys: list[str]) -> None:
    reason = refusal(overrides)
    sets = pasted(reason, offer)
    assert [s.split("=")[0] for s in sets] == keys, (case, reason)
    outcome = simulate(load_config(PAPER, [LIMITS, *overrides, *sets]))
    assert outcome.trip is None, (case, reason, outcome.trip)
    # The largest: one step (0.1 mm) more is refused again.
    if keys == ["trajectory.amplitude_m"]:
        value = float(sets[0].split("=")[1])
        assert simulate(load_config(PAPER, [LIMITS, *overrides, f"trajectory.amplitude_m={value + 2e-4}"])).trip


def test_segments_say_plainly_that_no_single_key_fixes_them() -> None:
    segments = "trajectory.segments=[{kind: point_to_point, start_m: 0, end_m: 0.6, duration_s: 1}]"
    reason = refusal(["trajectory.kind=segments", segments])
    assert "no single key fixes it: keep every segment of trajectory.segments inside [-0.47, 0.47]" in reason


def test_rig_simulate_prints_the_set_and_the_pasted_command_runs() -> None:
    argv = [sys.executable, "-m", "rig.cli", "simulate", str(PAPER), "--no-log", "--set", LIMITS]
    refused = subprocess.run(argv, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert refused.returncode == 1
    line = [text for text in refused.stderr.splitlines() if "refused before start" in text][-1]
    words = line.split("fits: ", 1)[1].split(";")[0].split()
    assert words[0] == "--set" and words[1].startswith("trajectory.amplitude_m=")
    done = subprocess.run([*argv, *words], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-1000:]

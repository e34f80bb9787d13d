"""Microbenchmark: controller update() and estimator update() cost (median, p99 per call).

Run: .venv/bin/python -m bench.controllers
"""

from __future__ import annotations

import dataclasses
import statistics
import time

from controllers.estimator import EstimatorParams, build_estimator
from controllers.registry import ControllerSettings, build_controller, build_trajectory
from controllers.types import CylinderParams, State, ValveLayout

CALLS, BATCH = 20000, 20


def _time_calls(call, n=CALLS, batch=BATCH) -> tuple[float, float]:
    """Median and p99 of the per-call time in microseconds, timed in batches (timer resolution)."""
    samples = []
    for i in range(n // batch):
        start = time.perf_counter_ns()
        for j in range(batch):
            call(i * batch + j)
        samples.append((time.perf_counter_ns() - start) / batch / 1000.0)
    samples.sort()
    return statistics.median(samples), samples[int(0.99 * (len(samples) - 1))]


def main() -> None:
    five = CylinderParams()
    two = dataclasses.replace(five, layout=ValveLayout.TWO_THREE_PORT)
    trajectory = build_trajectory("cosine")
    references = [trajectory.sample(k * 1e-3) for k in range(2000)]
    states = [State(r.theta1 + 1e-4, r.theta2 - 1e-3, 3.2e5, 3.0e5, 0.4) for r in references]
    rows = []
    for name, cylinder in (("eq16", five), ("eq17", two), ("eq19", five), ("eq20", two), ("eq24", five),
                           ("pid", five)):
        for compensated in (False, True):
            law = build_controller(name, cylinder, ControllerSettings(friction_compensation=compensated))
            med, p99 = _time_calls(lambda k: law.update(k * 1e-3, states[k % 2000], references[k % 2000]))
            rows.append((name + (" + friction" if compensated else ""), med, p99))
    sample = [round(r.theta1 / 1e-6) * 1e-6 for r in references]
    for kind in ("observer", "polyfit"):
        estimator = build_estimator(EstimatorParams(kind=kind))
        estimator.reset(sample[0])
        med, p99 = _time_calls(lambda k: estimator.update(k * 1e-3, sample[k % 2000]))
        rows.append((f"estimator {kind}", med, p99))
    med, p99 = _time_calls(lambda k: trajectory.sample((k % 2000) * 1e-3))
    rows.append(("trajectory.sample", med, p99))
    baseline = rows[0][1]
    print(f"{'call':<28}{'median us':>11}{'p99 us':>10}{'vs eq16':>9}")
    for label, med, p99 in rows:
        print(f"{label:<28}{med:>11.2f}{p99:>10.2f}{med / baseline:>9.2f}")


if __name__ == "__main__":
    main()

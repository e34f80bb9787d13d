"""The service keeps its own threads off the rig loop's CPU; its jobs get every CPU back."""

from __future__ import annotations

from rig.config import load_config
from rig.service.runner import service_cpus
from tests.service.server import ROOT

CONFIG = ROOT / "configs" / "emulator-udp.yaml"


def realtime(*overrides: str):
    return load_config(CONFIG, list(overrides)).loop.realtime


def test_the_service_leaves_the_loops_cpu_to_the_loop() -> None:
    assert service_cpus(realtime(), {0, 1}) == {0}                          # auto: the loop takes the last
    assert service_cpus(realtime(), {0, 1, 2, 3}) == {0, 1, 2}
    assert service_cpus(realtime("loop.realtime.cpu=1"), {0, 1, 2, 3}) == {0, 2, 3}


def test_nothing_to_leave_means_every_cpu() -> None:
    assert service_cpus(realtime(), {0}) == {0}                             # one CPU: shared anyway
    assert service_cpus(realtime("loop.realtime.cpu=null"), {0, 1}) == {0, 1}   # the loop is not pinned
    assert service_cpus(realtime("loop.realtime.sched_fifo=false"), {0, 1}) == {0, 1}
    assert service_cpus(realtime("loop.realtime.enabled=false"), {0, 1}) == {0, 1}
    assert service_cpus(realtime("loop.realtime.cpu=7"), {0, 1}) == {0, 1}  # not this machine's CPU

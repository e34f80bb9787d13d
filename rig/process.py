"""What a long-running rig process sets up around its work, shared by `rig run` and `rig emulate`.

- SIGINT/SIGTERM become a stop request that the process's own loop polls (the loop then
  takes its safe path itself; nothing is torn down inside a signal handler);
- the real-time options of `loop.realtime` (each granted or refused with a note);
- the plant's compiled integrator loaded before the first deadline (numba loads its
  cache on the first call: ~0.3 s that must not fall inside a cycle or the first SYNC).
"""

from __future__ import annotations

import signal
import subprocess
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType

from plant_emulator.model import PlantParams, PlantState
from plant_emulator.plant import Plant
from rig import config as cfg
from rig.clock import RealtimeReport, Role, apply_realtime, realtime_request


@contextmanager
def stop_on_signals(request_stop: Callable[[str], None], restore: bool = True) -> Iterator[None]:
    """SIGINT/SIGTERM call request_stop(signal name) while the block runs.

    With restore=False (the command line) the signals are ignored afterwards: Python resets
    its own handlers to the default while the interpreter shuts down, and a late Ctrl-C there
    would otherwise kill the process with the signal instead of the run's exit code.
    """

    def handler(signum: int, _frame: FrameType | None) -> None:
        request_stop(signal.Signals(signum).name)

    previous = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old if restore else signal.SIG_IGN)


def claim_realtime(options: cfg.Realtime, role: Role, lockstep: bool = False) -> RealtimeReport:
    """Ask for what loop.realtime gives this process's role (nothing but the gc in lockstep);
    release with rig.clock.release_realtime."""
    return apply_realtime(realtime_request(options, role, lockstep=lockstep))


def warm_up_plant(params: PlantParams, initial: PlantState, substep_s: float, period_s: float) -> None:
    """One throwaway step of a throwaway plant: the compiled integrator is loaded from here on."""
    Plant(params, initial, substep_s=substep_s).advance(period_s, (0.0,) * params.valve_count)


def stop_process(proc: subprocess.Popen, timeout_s: float = 10.0) -> tuple[str, str]:
    """SIGTERM a child (a `rig emulate` or `rig run`) and collect its output; SIGKILL if it hangs."""
    if proc.poll() is None:
        proc.terminate()
    try:
        return proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.kill()
        return proc.communicate(timeout=5)

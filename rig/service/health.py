"""The health check before the first job, between jobs and on a schedule: `rig bus scan` (every device
present with its configured identity) and `rig commission CONFIG sensors` (sensors plausible with the
valve disabled), each as its own process that ends with the service (rig.service.tethered): the service
never opens the bus itself.

A device missing or a bus that does not open: the rig is offline (it may come back). A device that
answers with the wrong identity, or a sensor check failed twice running: a fault, latched until an
operator clears it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

SCAN_TIMEOUT_S = 60.0
SENSORS_TIMEOUT_S = 120.0
SENSOR_ATTEMPTS = 2     # a fault latches when the check fails twice: once may be the machine holding it up


def check(config_path: Path, sensors: bool = True) -> tuple[bool, str, bool]:
    """(devices seen and sane, one line, whether it is a fault to latch)."""
    scan = _rig(["bus", "scan", str(config_path), "--json"], SCAN_TIMEOUT_S)
    if scan is None:
        return False, "bus scan did not finish", False
    if scan.returncode == 2 or not scan.stdout.strip().startswith("{"):
        return False, f"bus: {_line(scan.stderr) or 'cannot be opened'}", False
    nodes = json.loads(scan.stdout)["nodes"]
    missing = [n["role"] for n in nodes if n.get("problem") and n.get("state") is None and n.get("identity") is None]
    wrong = [f"{n['role']}: {n['problem']}" for n in nodes if n.get("problem") and n["role"] not in missing]
    if missing:
        return False, f"not answering: {', '.join(missing)}", False
    if wrong:
        return False, "; ".join(wrong), True
    if not sensors:
        return True, "devices as configured", False
    failed = ""
    for _attempt in range(SENSOR_ATTEMPTS):
        failed = _sensors_fail(config_path)
        if not failed:
            return True, "devices as configured, sensors plausible (valve disabled)", False
    return False, failed, True


def _sensors_fail(config_path: Path) -> str:
    """Why `rig commission CONFIG sensors` failed, or "" when it passed."""
    with tempfile.TemporaryDirectory(prefix="rig-health-") as tmp:
        judged = _rig(["commission", str(config_path), "sensors", "--yes", "--quiet",
                       "--calibration", str(Path(tmp) / "calibration.yaml"),
                       "--set", f"logging.directory={tmp}"], SENSORS_TIMEOUT_S)
    if judged is None:
        return "sensor check did not finish"
    if judged.returncode != 0:
        return _line(judged.stderr) or f"sensor check failed ({judged.returncode})"
    return ""


def _rig(args: list[str], timeout_s: float) -> subprocess.CompletedProcess | None:
    try:
        return subprocess.run([sys.executable, "-m", "rig.service.tethered", str(os.getpid()), *args],
                              capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return None


def _line(text: str) -> str:
    lines = [line for line in text.splitlines() if line.strip()]
    return lines[-1][:500] if lines else ""

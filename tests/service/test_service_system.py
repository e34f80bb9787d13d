"""`rig serve` as the one master of an emulated rig: `rig emulate`, a bus monitor and the service in a
private network namespace (udp_multicast), the test's clients outside it through the service's Unix socket."""

from __future__ import annotations

import hashlib
import json
import os
import sys
import threading
import time
from pathlib import Path

import pytest

from logs.reader import read_run
from tests.service.rig_service import rig_service, wait_rig_state
from tests.service.server import ROOT, wait_job, wait_ready
from tests.system.netns import NetNs
from tests.system.rig_processes import STALL_SIGNS, timing_stall

pytestmark = [pytest.mark.system, pytest.mark.netns, pytest.mark.slow, pytest.mark.realtime]

ENDED = ("succeeded", "failed", "error", "cancelled", "interrupted", "expired")
PLAN = """
name: service-smoke
config: configs/emulator-udp.yaml
criteria: {trip: none}
scenarios:
  - name: short
    set: {trajectory.duration_s: 1.0}
"""


def succeeded_or_stalled(state: str, trip: str | None) -> bool:
    """A real-time job that succeeded, or tripped on a stalled machine's silence (the protection working)."""
    return state == "succeeded" or (state == "failed" and any(sign in (trip or "") for sign in STALL_SIGNS))


def _iso(text: str) -> float:
    import datetime as dt

    return dt.datetime.fromisoformat(text).timestamp()


def test_six_jobs_from_three_clients_never_overlap_and_run_in_queue_order(netns: NetNs, tmp_path: Path) -> None:
    with rig_service(netns, tmp_path) as (service, _monitor):
        wait_rig_state(service, ("idle",))
        admin = service.client("admin")
        second = admin.post("/api/tokens", json={"name": "operator2", "role": "operator"}).json()["token"]
        service.tokens["operator2"] = second
        lead = service.tokens["lead"] = admin.post("/api/tokens", json={"name": "lead", "role": "operator"}).json()["token"]
        assert lead
        assert service.client("lead").post("/api/rig/lease", json={"ttl_s": 300}).status_code == 201   # holds the queue
        jobs = [("operator", {"kind": "run", "duration_s": 1.0, "priority": 0}),
                ("operator2", {"kind": "run", "duration_s": 1.0, "priority": 2}),
                ("operator", {"kind": "test", "plan_yaml": PLAN, "plan_name": "smoke.yaml", "target": "rig",
                              "priority": 1}),
                ("operator2", {"kind": "run", "duration_s": 1.0, "priority": 0}),
                ("admin", {"kind": "run", "duration_s": 1.0, "priority": 2}),
                ("operator", {"kind": "run", "duration_s": 1.0, "priority": 1})]
        ids: list[int] = [0] * len(jobs)

        def submit(indices: list[int], role: str) -> None:
            with service.client(role) as client:
                for i in indices:
                    answer = client.post("/api/jobs", json=jobs[i][1])
                    assert answer.status_code == 201, answer.text
                    ids[i] = answer.json()["id"]

        by_client: dict[str, list[int]] = {}
        for i, (role, _) in enumerate(jobs):
            by_client.setdefault(role, []).append(i)
        threads = [threading.Thread(target=submit, args=(indices, role)) for role, indices in by_client.items()]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        time.sleep(2)
        assert all(admin.get(f"/api/jobs/{i}").json()["state"] == "queued" for i in ids)   # not the holder's
        assert service.client("lead").delete("/api/rig/lease").status_code == 200
        done = [wait_job(admin, i, ENDED, timeout_s=600) for i in ids]
        for job in done:
            # The queue's order and the jobs' exclusion are what this test judges: they hold either way.
            assert succeeded_or_stalled(job["state"], job["trip"]), job
            assert job["summary"], job
            for artifact in job["artifacts"]:
                body = admin.get(artifact["url"]).content
                assert hashlib.sha256(body).hexdigest() == artifact["sha256"], artifact["name"]
        assert any(j["state"] == "succeeded" and j["kind"] == "run" for j in done), done
        intervals = sorted((_iso(j["started_at"]), _iso(j["ended_at"]), j["id"]) for j in done)
        for (_, end, _), (start, _, _) in zip(intervals, intervals[1:], strict=False):
            assert start >= end, intervals
        waited = done
        started = sorted(waited, key=lambda j: _iso(j["started_at"]))
        expected = sorted(waited, key=lambda j: (-j["priority"], _iso(j["submitted_at"]), j["id"]))
        assert [j["id"] for j in started] == [j["id"] for j in expected]
        runs = [j for j in done if j["kind"] == "run"]
        assert all("run.mcap" in {a["name"] for a in j["artifacts"]} for j in runs)
        plan = next(j for j in done if j["kind"] == "test")
        assert plan["verdicts"][0]["case"] == "short" and "junit.xml" in {a["name"] for a in plan["artifacts"]}
        trend = admin.get("/api/figures", params={"key": "max_abs_error_m", "kind": "run"}).json()["points"]
        assert len(trend) == len(runs)


def test_cancel_and_estop_answer_after_the_valve_is_disabled_on_the_bus(netns: NetNs, tmp_path: Path) -> None:
    with rig_service(netns, tmp_path) as (service, monitor):
        wait_rig_state(service, ("idle",))
        operator = service.client("operator")
        for stop_by in ("cancel", "estop"):
            before = time.time()
            job = operator.post("/api/jobs", json={"kind": "run", "duration_s": 30}).json()
            monitor.wait_enabled_after(before)
            time.sleep(1.0)
            asked = time.time()
            if stop_by == "cancel":
                answer = operator.post(f"/api/jobs/{job['id']}/cancel")
            else:
                answer = service.client("viewer").post("/api/rig/estop")   # every token may e-stop
            answered = time.time()
            assert answer.status_code == 200 and answer.json()["safe"] is True, answer.text
            safe = monitor.safe_after(asked, timeout_s=5)
            assert safe is not None and safe <= answered, (asked, safe, answered)
            ended = wait_job(operator, job["id"], ENDED)
            assert ended["state"] == "cancelled", ended
            log = next(a for a in ended["artifacts"] if a["name"] == "run.mcap")
            path = tmp_path / f"{stop_by}.mcap"
            path.write_bytes(operator.get(log["url"]).content)
            assert read_run(path).complete
            kinds = [e["kind"] for e in operator.get(f"/api/jobs/{job['id']}/events").json()["events"]]
            # the loop's own states, then the service's stop, the safe command, the end: in that order
            assert kinds[-1] == "end" and "state" in kinds, kinds
            assert kinds.index("stop") < kinds.index("safe") < kinds.index("end"), kinds
        rig = operator.get("/api/rig").json()
        assert rig["state"] == "fault" and "e-stop by viewer" in rig["fault"]     # an e-stop latches
        blocked = operator.post("/api/jobs", json={"kind": "run", "duration_s": 1}).json()
        time.sleep(2)
        assert operator.get(f"/api/jobs/{blocked['id']}").json()["state"] == "queued"
        assert service.client("submitter").post("/api/rig/clear").status_code == 403
        assert operator.post("/api/rig/clear").json()["cleared"]
        done = wait_job(operator, blocked["id"], ENDED, timeout_s=300)
        assert succeeded_or_stalled(done["state"], done["trip"]), done
        cpus = os.sched_getaffinity(0)
        if len(cpus) >= 2:   # the job's loop took the last CPU, as `rig run` does; the service keeps off it
            realtime = done["summary"]["realtime"]
            assert realtime["cpu"] == max(cpus) and realtime["cpu_affinity"], realtime
            assert max(cpus) not in os.sched_getaffinity(service.process.pid)


def test_the_live_stream_gives_state_events_and_cycles_and_a_late_joiner_the_last_second(
        netns: NetNs, tmp_path: Path) -> None:
    with rig_service(netns, tmp_path) as (service, monitor):
        wait_rig_state(service, ("idle",))
        operator = service.client("operator")
        before = time.time()
        job = operator.post("/api/jobs", json={"kind": "run", "duration_s": 4}).json()
        monitor.wait_enabled_after(before)
        time.sleep(1.5)
        late: list[dict] = []
        arrived: list[float] = []
        with operator.stream("GET", f"/api/jobs/{job['id']}/live") as stream:
            assert stream.headers["content-type"].startswith("text/event-stream")
            for line in stream.iter_lines():
                if line.startswith("data: "):
                    late.append(json.loads(line[6:]))
                    arrived.append(time.monotonic())
        assert late[0]["type"] == "state" and late[0]["state"] == "running"
        # what came at once (the replay) covers about the last second of cycles
        first_cycles = [m for m, t in zip(late, arrived, strict=True) if m["type"] == "cycles" and t - arrived[0] < 0.05]
        span = first_cycles[-1]["samples"][-1][0] - first_cycles[0]["samples"][0][0]
        assert 0.5 <= span <= 1.3, span                      # about the last second, straight away
        samples = [s for m in late if m["type"] == "cycles" for s in m["samples"]]
        t = [s[0] for s in samples]
        rate = (len(t) - 1) / (t[-1] - t[0])
        assert rate <= 51, rate                               # decimated to at most 50 Hz
        assert any(m["type"] == "event" for m in late)
        assert late[-1]["type"] == "state" and late[-1]["final"]
        assert succeeded_or_stalled(late[-1]["state"], operator.get(f"/api/jobs/{job['id']}").json()["trip"]), late[-1]


def stalled_into_staleness(job: dict, tmp_path: Path) -> bool:
    """A run the queue started after the restart, tripped on stale sensors because the VM held it up.

    What this test checks is the queue (run once, after the restart); a staleness trip is the loop's
    protection working when its own log shows the machine stalled it (late wake-ups, stale frames).
    """
    if job["state"] != "failed" or not (job["reason"] or "").startswith("sensor stale"):
        return False
    log = tmp_path / "data" / "jobs" / str(job["id"]) / "run.mcap"
    return timing_stall(log) is not None


@pytest.mark.parametrize("round_", range(5))
def test_sigkill_mid_run_interrupts_the_job_recovers_its_log_and_runs_the_queue_after(
        netns: NetNs, tmp_path: Path, round_: int) -> None:
    with rig_service(netns, tmp_path) as (service, monitor):
        wait_rig_state(service, ("idle",))
        operator = service.client("operator")
        before = time.time()
        running = operator.post("/api/jobs", json={"kind": "run", "duration_s": 30}).json()
        queued = operator.post("/api/jobs", json={"kind": "run", "duration_s": 1}).json()
        monitor.wait_enabled_after(before)
        time.sleep(1.0 + 0.3 * round_)
        killed = time.time()
        service.kill()
        # the child's e-stop path (it dies with the service) or else the valve's own heartbeat consumer
        # The wait is for the monitor to report (a normal-priority process, starved on a loaded machine beside
        # the FIFO loop and emulator: seen once at 25 % steal); the verdict is the frame's kernel stamp.
        safe = monitor.safe_after(killed, timeout_s=30, valve_own=True)
        assert safe is not None and safe - killed <= 0.3 + 0.2, (killed, safe)   # within the valve's consumer time
        service.restart()
        wait_ready(service)
        operator = service.client("operator")
        interrupted = operator.get(f"/api/jobs/{running['id']}").json()
        assert interrupted["state"] == "interrupted" and "log recovered" in interrupted["reason"], interrupted
        names = {a["name"] for a in interrupted["artifacts"]}
        assert "run-recovered.mcap" in names, names
        after = wait_job(operator, queued["id"], ENDED, timeout_s=300)
        assert after["state"] == "succeeded" or stalled_into_staleness(after, tmp_path), after["reason"]
        all_jobs = operator.get("/api/jobs").json()["jobs"]
        assert sorted(j["id"] for j in all_jobs) == sorted([running["id"], queued["id"]])   # nothing run twice
        assert operator.get(f"/api/jobs/{running['id']}").json()["state"] == "interrupted"


def test_a_second_service_on_the_same_bus_is_refused(netns: NetNs, tmp_path: Path) -> None:
    with rig_service(netns, tmp_path) as (service, _monitor):
        done = netns.run([sys.executable, "-m", "rig.cli", "serve", str(ROOT / "configs" / "emulator-udp.yaml"),
                          "--data", str(tmp_path / "other"), "--uds", str(tmp_path / "other.sock")], cwd=ROOT)
        assert done.returncode == 2 and "the bus" in done.stderr and "already served" in done.stderr, done.stderr

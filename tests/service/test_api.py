"""The HTTP API against a real `rig serve` process (uvicorn on loopback, its own DATA directory)."""

from __future__ import annotations

import hashlib
import time

import httpx
import pytest

from tests.service.server import ROOT, Service, rig, start_service, wait_job

pytestmark = pytest.mark.system

SHORT = ["trajectory.duration_s=0.5"]


def test_health_answers_without_a_token_and_the_rest_needs_one(service: Service) -> None:
    with service.client(None) as anonymous:
        health = anonymous.get("/api/health")
        assert health.status_code == 200 and health.json()["ok"] is True
        assert health.json()["rig"] == "offline"          # --no-rig: the bus is never opened
        for path in ("/api/rig", "/api/jobs", "/api/audit"):
            answer = anonymous.get(path)
            assert answer.status_code == 401, path
            assert answer.headers["www-authenticate"] == "Bearer"
    with service.client("viewer") as viewer:
        assert viewer.get("/api/rig").json()["state"] == "offline"
    assert service.client(None).get("/openapi.json").json()["paths"]["/api/jobs/{job_id}/live"]
    assert "swagger" in service.client(None).get("/docs").text.lower()


def test_auth_matrix_and_its_audit_rows(service: Service) -> None:
    simulate = {"kind": "simulate", "set": SHORT}
    run = {"kind": "run", "duration_s": 1}
    with service.client(None) as anonymous:
        assert anonymous.post("/api/jobs", json=simulate).status_code == 401
    with httpx.Client(base_url=service.url, headers={"Authorization": "Bearer rig_not-a-token"}) as stranger:
        assert stranger.post("/api/jobs", json=simulate).status_code == 401
    assert service.client("viewer").post("/api/jobs", json=simulate).status_code == 403
    submitter = service.client("submitter")
    refused = submitter.post("/api/jobs", json=run)
    assert refused.status_code == 403 and "operator" in refused.json()["detail"]
    assert submitter.post("/api/jobs", json={"kind": "test", "plan": "plans/paper.yaml", "target": "rig"}).status_code == 403
    assert submitter.post("/api/jobs", json=simulate).status_code == 201
    accepted = service.client("operator").post("/api/jobs", json=run)
    assert accepted.status_code == 201 and accepted.json()["state"] == "queued"   # offline: it waits
    assert service.client("operator").get("/api/audit").status_code == 403
    # a revoked token is refused from then on
    extra = rig("serve", "token", "add", "temp", "--role", "operator", "--data", str(service.data)).stdout.strip()
    assert rig("serve", "token", "revoke", "temp", "--data", str(service.data)).returncode == 0
    with httpx.Client(base_url=service.url, headers={"Authorization": f"Bearer {extra}"}) as revoked:
        assert revoked.get("/api/rig").status_code == 401
        assert revoked.post("/api/jobs", json=run).status_code == 401
    audit = service.client("admin").get("/api/audit", params={"limit": 100}).json()["audit"]
    rows = [(row["who"], row["status"]) for row in audit if row["path"] == "/api/jobs"]
    for expected in [("-", 401), ("viewer", 403), ("submitter", 403), ("submitter", 201), ("operator", 201)]:
        assert expected in rows, (expected, rows)
    assert rows.count(("-", 401)) >= 3          # no token, an unknown one, a revoked one
    assert not any(token in str(audit) for token in service.tokens.values())


def test_bad_requests_are_answered_and_nothing_is_queued(service: Service) -> None:
    client = service.client("operator")
    headers = {"content-type": "application/json"}
    malformed = client.post("/api/jobs", content=b'{"kind": "run",', headers=headers)
    assert malformed.status_code == 422 and "JSON" in malformed.json()["detail"]
    unknown = client.post("/api/jobs", json={"kind": "dance"})
    assert unknown.status_code == 422 and unknown.json()["detail"].startswith("kind:")
    missing = client.post("/api/jobs", json={"kind": "commission"})
    assert missing.status_code == 422 and missing.json()["detail"] == "step: missing"
    bad_key = client.post("/api/jobs", json={"kind": "run", "set": ["controller.nmae=eq19"]})
    assert bad_key.status_code == 422 and "controller.nmae" in bad_key.json()["detail"]
    bad_value = client.post("/api/jobs", json={"kind": "run", "duration_s": -1})
    assert bad_value.status_code == 422 and "duration_s" in bad_value.json()["detail"]
    bus = client.post("/api/jobs", json={"kind": "run", "set": ["can.channel=elsewhere"]})
    assert bus.status_code == 422 and "can.channel" in bus.json()["detail"]
    step = client.post("/api/jobs", json={"kind": "commission", "step": "dance"})
    assert step.status_code == 422 and "step" in step.json()["detail"]
    plan = client.post("/api/jobs", json={"kind": "test", "plan": "../../etc/passwd"})
    assert plan.status_code == 422 and "outside" in plan.json()["detail"]
    big = client.post("/api/jobs", content=b"{" + b" " * (1 << 20) + b"}", headers=headers)
    assert big.status_code == 413
    assert client.get("/api/jobs").json()["jobs"] == []
    assert client.get("/api/jobs/999").status_code == 404
    assert client.post("/api/jobs/999/cancel").status_code == 404


def test_a_simulation_job_keeps_its_figures_and_artifacts(service: Service) -> None:
    client = service.client("submitter")
    job = client.post("/api/jobs", json={"kind": "simulate", "set": SHORT}).json()
    done = wait_job(client, job["id"], ("succeeded", "failed", "error"))
    assert done["state"] == "succeeded", done
    assert done["exit_code"] == 0 and done["summary"]["max_abs_error_m"] > 0
    assert "trajectory:" in done["config_yaml"] and done["overrides"] == SHORT and done["version"]
    names = {a["name"]: a for a in done["artifacts"]}
    assert "simulate.mcap" in names and "config.yaml" in names
    log = client.get(names["simulate.mcap"]["url"])
    assert log.status_code == 200 and hashlib.sha256(log.content).hexdigest() == names["simulate.mcap"]["sha256"]
    for name in ("../rig.db", "..%2Frig.db", "%2e%2e/rig.db", "/etc/passwd", "spec.json", "nothing"):
        assert client.get(f"/api/jobs/{job['id']}/artifacts/{name}").status_code == 404, name
    events = client.get(f"/api/jobs/{job['id']}/events").json()
    assert events["events"][-1]["kind"] == "end" and events["events"][-1]["message"] == "succeeded", events
    assert client.get("/api/jobs/999999/events").status_code == 404
    assert client.get(f"/api/jobs/{job['id']}/events", params={"limit": 0}).status_code == 422
    trend = client.get("/api/figures", params={"key": "max_abs_error_m", "kind": "simulate"}).json()
    assert [p["job"] for p in trend["points"]] == [job["id"]]
    assert trend["points"][0]["value"] == done["summary"]["max_abs_error_m"]
    assert done["controller"] == "eq16" and trend["points"][0]["controller"] == "eq16"
    other = client.post("/api/jobs", json={"kind": "simulate", "set": [*SHORT, "controller.name=eq24"]}).json()
    wait_job(client, other["id"], ("succeeded", "failed", "error"))
    by_law = {law: [p["job"] for p in client.get("/api/figures", params={"key": "max_abs_error_m",
                                                                         "controller": law}).json()["points"]]
              for law in ("eq16", "eq24", "eq20")}
    assert by_law == {"eq16": [job["id"]], "eq24": [other["id"]], "eq20": []}
    config = done["config"]
    assert len(client.get("/api/figures", params={"key": "max_abs_error_m", "config": config}).json()["points"]) == 2
    assert client.get("/api/figures", params={"key": "max_abs_error_m", "config": "other.yaml"}).json()["points"] == []
    listed = client.get("/api/jobs", params={"controller": "eq24"}).json()["jobs"]
    assert [j["id"] for j in listed] == [other["id"]] and listed[0]["controller"] == "eq24"


def test_queue_order_is_priority_then_submission_and_history_pages(service: Service) -> None:
    client = service.client("operator")
    ids = [client.post("/api/jobs", json={"kind": "run", "duration_s": 1, "priority": p}).json()["id"]
           for p in (0, 5, 0, 5, -1)]
    positions = {i: client.get(f"/api/jobs/{i}").json()["queue_position"] for i in ids}
    assert sorted(ids, key=positions.get) == [ids[1], ids[3], ids[0], ids[2], ids[4]]
    first = client.get("/api/jobs", params={"limit": 2}).json()
    assert [j["id"] for j in first["jobs"]] == [ids[4], ids[3]]
    second = client.get("/api/jobs", params={"limit": 2, "cursor": first["next_cursor"]}).json()
    assert [j["id"] for j in second["jobs"]] == [ids[2], ids[1]]
    assert client.get("/api/jobs", params={"kind": "simulate"}).json()["jobs"] == []
    oldest = client.get("/api/jobs", params={"limit": 3, "order": "oldest"}).json()
    assert [j["id"] for j in oldest["jobs"]] == ids[:3]
    rest = client.get("/api/jobs", params={"limit": 3, "order": "oldest", "cursor": oldest["next_cursor"]}).json()
    assert [j["id"] for j in rest["jobs"]] == ids[3:] and rest["next_cursor"] is None
    assert client.get("/api/jobs", params={"order": "sideways"}).status_code == 422
    assert [j["id"] for j in client.get("/api/jobs", params={"owner": "operator"}).json()["jobs"]] == ids[::-1]
    cancelled = client.post(f"/api/jobs/{ids[0]}/cancel").json()
    assert cancelled["state"] == "cancelled"
    assert client.get(f"/api/jobs/{ids[2]}").json()["queue_position"] == 3


def test_a_second_service_on_the_same_database_is_refused(service: Service, tmp_path) -> None:
    done = rig("serve", str(ROOT / "configs" / "paper.yaml"), "--data", str(service.data), "--port", "1", "--no-rig")
    assert done.returncode == 2
    assert "already served" in done.stderr and len(done.stderr.strip().splitlines()) == 1


def test_tokens_and_queue_survive_a_restart(tmp_path) -> None:
    service = start_service(tmp_path / "data", ROOT / "configs" / "paper.yaml")
    try:
        job = service.client("operator").post("/api/jobs", json={"kind": "run", "duration_s": 1}).json()
        service.stop()
        service.restart()
        from tests.service.server import wait_ready

        wait_ready(service)
        assert service.client("operator").get(f"/api/jobs/{job['id']}").json()["state"] == "queued"
    finally:
        service.stop()


def test_leases_are_held_renewed_refused_to_others_and_expire(service: Service) -> None:

    operator, admin = service.client("operator"), service.client("admin")
    assert service.client("submitter").post("/api/rig/lease", json={"ttl_s": 60}).status_code == 403
    taken = operator.post("/api/rig/lease", json={"ttl_s": 60})
    assert taken.status_code == 201 and taken.json()["holder"] == "operator"
    assert admin.post("/api/rig/lease", json={"ttl_s": 60}).status_code == 409
    assert admin.post("/api/rig/lease/renew", json={"ttl_s": 60}).status_code == 409
    assert operator.post("/api/rig/lease/renew", json={"ttl_s": 3}).status_code == 200
    assert operator.get("/api/rig").json()["lease"]["holder"] == "operator"   # (3 s: room for a slow answer)
    time.sleep(4.5)
    assert operator.get("/api/rig").json()["lease"] is None            # expired: the rig is free
    assert admin.post("/api/rig/lease", json={"ttl_s": 60}).status_code == 201
    assert admin.delete("/api/rig/lease").status_code == 200
    assert operator.delete("/api/rig/lease").status_code == 409
    assert operator.post("/api/rig/lease", json={"ttl_s": -1}).status_code == 422


def test_a_commissioning_motion_waits_for_an_operator_to_confirm(service: Service) -> None:
    submitter, operator = service.client("submitter"), service.client("operator")
    job = submitter.post("/api/jobs", json={"kind": "commission", "step": "valve", "sim": True}).json()
    asking = wait_job(submitter, job["id"], ("awaiting_confirmation", "failed", "error", "succeeded"))
    assert asking["state"] == "awaiting_confirmation", asking
    assert asking["question"].startswith("about to move:")
    assert submitter.post(f"/api/jobs/{job['id']}/confirm", json={"answer": "yes"}).status_code == 403
    assert operator.post(f"/api/jobs/{job['id']}/confirm", json={"answer": "maybe"}).status_code == 422
    answered = operator.post(f"/api/jobs/{job['id']}/confirm", json={"answer": "yes"})
    assert answered.status_code == 200 and answered.json()["question"] == asking["question"]
    done = wait_job(submitter, job["id"], ("succeeded", "failed", "error", "cancelled"), timeout_s=300)
    assert done["state"] == "succeeded", done
    assert "calibration.yaml" in {a["name"] for a in done["artifacts"]}


def test_a_commissioning_motion_streams_its_cycles_live(service: Service) -> None:
    """As a run does: decimated cycles of each motion, its events, then the job's final state."""
    import json
    import threading

    operator = service.client("operator")
    job = operator.post("/api/jobs", json={"kind": "commission", "step": "valve", "sim": True}).json()
    wait_job(operator, job["id"], ("awaiting_confirmation",))
    messages: list[dict] = []
    opened = threading.Event()

    def follow() -> None:
        with service.client("viewer") as viewer, viewer.stream("GET", f"/api/jobs/{job['id']}/live",
                                                               timeout=120) as stream:
            opened.set()
            for line in stream.iter_lines():
                if line.startswith("data: "):
                    messages.append(json.loads(line[6:]))
                    if messages[-1].get("final"):
                        return

    reader = threading.Thread(target=follow, daemon=True)
    reader.start()
    assert opened.wait(30)
    assert operator.post(f"/api/jobs/{job['id']}/confirm", json={"answer": "yes"}).status_code == 200
    reader.join(timeout=300)
    cycles = [m for m in messages if m["type"] == "cycles"]
    assert cycles and all(len(m["fields"]) == len(m["samples"][0]) for m in cycles), [m["type"] for m in messages]
    assert "position_m" in cycles[0]["fields"]
    assert messages[-1]["type"] == "state" and messages[-1]["state"] == "succeeded", messages[-1]


def follow_live(service: Service, job_id: int) -> list[dict]:
    """The job's live stream until its final state."""
    import json

    messages: list[dict] = []
    with service.client("viewer") as viewer, viewer.stream("GET", f"/api/jobs/{job_id}/live", timeout=120) as stream:
        for line in stream.iter_lines():
            if line.startswith("data: "):
                messages.append(json.loads(line[6:]))
                if messages[-1].get("final"):
                    break
    return messages


def test_a_simulation_streams_its_cycles_live_and_a_plan_its_cases(service: Service) -> None:
    client = service.client("submitter")
    job = client.post("/api/jobs", json={"kind": "simulate", "set": ["trajectory.duration_s=20"]}).json()
    messages = follow_live(service, job["id"])
    cycles = [m for m in messages if m["type"] == "cycles"]
    assert cycles, [m["type"] for m in messages]
    t = [s[0] for m in cycles for s in m["samples"]]
    assert t == sorted(t) and t[-1] > 1.0                 # model time, paced: the latest samples of each batch
    assert messages[-1]["state"] == "succeeded", messages[-1]
    plan = client.post("/api/jobs", json={"kind": "test", "plan": "plans/paper.yaml", "target": "sim",
                                          "only": ["eq16", "eq24"]}).json()
    done = wait_job(client, plan["id"], ("succeeded", "failed", "error"), timeout_s=300)
    events = client.get(f"/api/jobs/{plan['id']}/events").json()["events"]
    said = [e["message"] for e in events if e["kind"] == "case"]
    assert any("eq16" in line for line in said) and any("eq24" in line for line in said), (done["state"], said)


def test_a_commissioning_shows_each_step_as_it_completes(service: Service) -> None:
    """`all`: the steps before the first motion (bus, sensors) are in the job's report while the valve
    step waits for its confirmation; the report says what is still to come, and an event says each step."""
    operator = service.client("operator")
    job = operator.post("/api/jobs", json={"kind": "commission", "step": "all", "sim": True}).json()
    asking = wait_job(operator, job["id"], ("awaiting_confirmation", "failed", "error", "succeeded"), timeout_s=300)
    assert asking["state"] == "awaiting_confirmation", asking
    artifacts = {a["name"]: a for a in asking["artifacts"]}
    assert "report/index.html" in artifacts and "calibration.yaml" in artifacts, sorted(artifacts)
    # the sensors step's motion log is the job's (not left in the service's working directory)
    assert any(n.startswith("logs/") and "commission-sensors" in n and n.endswith(".mcap") for n in artifacts)
    page = operator.get(f"/api/jobs/{job['id']}/artifacts/report/index.html").text
    assert "<h2>bus</h2>" in page and "<h2>sensors</h2>" in page and "<h2>valve</h2>" not in page
    assert "still to come: valve, stroke, friction, tune" in page
    steps_said: list[str] = []
    for _ in range(100):   # the store takes the children's events every 0.5 s
        events = operator.get(f"/api/jobs/{job['id']}/events").json()["events"]
        steps_said = [e["message"].split()[1] for e in events if e["kind"] == "step"]
        if len(steps_said) >= 2:
            break
        time.sleep(0.1)
    assert steps_said == ["bus", "sensors"]
    assert artifacts["report/index.html"]["sha256"] == hashlib.sha256(page.encode()).hexdigest()
    # Cancelled while it asks: the child ends by itself (not killed after the service's grace), its
    # report rewritten once more at the end and attached afresh.
    assert operator.post(f"/api/jobs/{job['id']}/cancel").json()["safe"] is True
    done = wait_job(operator, job["id"], ("succeeded", "failed", "error", "cancelled"), timeout_s=120)
    assert done["state"] == "cancelled", done
    final = operator.get(f"/api/jobs/{job['id']}/artifacts/report/index.html").text
    assert "Stopped:" in final and "while asking: " in final and "still to come" not in final
    sha = {a["name"]: a["sha256"] for a in done["artifacts"]}["report/index.html"]
    assert sha == hashlib.sha256(final.encode()).hexdigest()


def test_a_commissioning_question_answered_no_cancels_the_job(service: Service) -> None:
    submitter, operator = service.client("submitter"), service.client("operator")
    job = submitter.post("/api/jobs", json={"kind": "commission", "step": "valve", "sim": True}).json()
    wait_job(submitter, job["id"], ("awaiting_confirmation",))
    assert operator.post(f"/api/jobs/{job['id']}/confirm", json={"answer": "no"}).status_code == 200
    done = wait_job(submitter, job["id"], ("succeeded", "failed", "error", "cancelled"))
    assert done["state"] == "failed" and "not confirmed" in (done["reason"] or ""), done


def test_a_job_not_started_within_its_queue_timeout_expires(service: Service) -> None:
    client = service.client("operator")
    waiting = client.post("/api/jobs", json={"kind": "run", "duration_s": 1, "queue_timeout_s": 1}).json()
    patient = client.post("/api/jobs", json={"kind": "run", "duration_s": 1}).json()
    expired = wait_job(client, waiting["id"], ("expired",), timeout_s=60)   # --no-rig: no rig job ever starts
    assert "queue_timeout_s 1 s" in expired["reason"] and expired["ended_at"], expired
    assert client.get(f"/api/jobs/{patient['id']}").json()["state"] == "queued"
    assert client.post("/api/jobs", json={"kind": "run", "duration_s": 1, "queue_timeout_s": -1}).status_code == 422


def test_a_job_past_its_max_duration_is_stopped(service: Service) -> None:
    client = service.client("submitter")
    long = ["trajectory.duration_s=400", "trajectory.period_s=4"]   # minutes of simulation: far past 2 s
    job = client.post("/api/jobs", json={"kind": "simulate", "set": long, "max_duration_s": 2}).json()
    done = wait_job(client, job["id"], ("succeeded", "failed", "error", "cancelled"), timeout_s=120)
    assert done["state"] == "cancelled" and "max_duration_s 2 s passed" in done["reason"], done
    kinds = [e["kind"] for e in client.get(f"/api/jobs/{job['id']}/events").json()["events"]]
    assert kinds[-1] == "end" and "trip" in kinds[kinds.index("stop"):], kinds   # the loop's e-stop trip after it


def test_an_unconfirmed_motion_is_cancelled_after_the_confirm_timeout(tmp_path) -> None:
    service = start_service(tmp_path / "data", ROOT / "configs" / "paper.yaml", args=("--no-rig", "--confirm-timeout", "1"))
    try:
        client = service.client("operator")
        job = client.post("/api/jobs", json={"kind": "commission", "step": "valve", "sim": True}).json()
        done = wait_job(client, job["id"], ("succeeded", "failed", "error", "cancelled"), timeout_s=120)
        assert done["state"] == "cancelled" and "nobody confirmed within 1 s" in done["reason"], done
    finally:
        service.stop()


@pytest.mark.parametrize("value", ["nan", "inf", "0", "-5"])
@pytest.mark.parametrize("option", ["--health-every", "--confirm-timeout"])
def test_a_period_that_is_not_a_positive_finite_number_is_one_line_and_exit_2(tmp_path, option, value) -> None:
    done = rig("serve", str(ROOT / "configs" / "paper.yaml"), "--no-rig", "--data", str(tmp_path), option, value)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines() == [done.stderr.strip()] and option in done.stderr, done.stderr
    assert "Traceback" not in done.stderr


def test_what_pages_poll_shows_a_change_at_the_next_poll(service: Service) -> None:
    """/api/rig and /api/jobs answer from memory between commits (rig.service.reads): a job submitted
    between two polls is in the second, and the queue count with it."""
    with service.client("operator") as client:
        for _ in range(3):      # polled as a page does: the later answers come from memory
            before_rig, before_jobs = client.get("/api/rig").json(), client.get("/api/jobs").json()["jobs"]
        job = client.post("/api/jobs", json={"kind": "run", "duration_s": 1}).json()    # offline: it waits
        assert client.get("/api/rig").json()["queued"] == before_rig["queued"] + 1
        listed = client.get("/api/jobs").json()["jobs"]
        assert listed[0]["id"] == job["id"] and len(listed) == len(before_jobs) + 1
        assert client.get("/api/jobs", params={"state": "queued"}).json()["jobs"][0]["id"] == job["id"]
        assert client.post(f"/api/jobs/{job['id']}/cancel").status_code == 200
        assert client.get("/api/jobs").json()["jobs"][0]["state"] == "cancelled"
        assert client.get("/api/rig").json()["queued"] == before_rig["queued"]


def test_a_revoked_token_that_was_in_use_is_refused_within_the_recheck_time(service: Service) -> None:
    from rig.service.reads import TOKEN_RECHECK_S

    extra = rig("serve", "token", "add", "temp", "--role", "viewer", "--data", str(service.data)).stdout.strip()
    with httpx.Client(base_url=service.url, headers={"Authorization": f"Bearer {extra}"}) as temp:
        assert temp.get("/api/rig").status_code == 200        # checked, and remembered
        assert rig("serve", "token", "revoke", "temp", "--data", str(service.data)).returncode == 0   # another process
        time.sleep(TOKEN_RECHECK_S + 0.5)
        assert temp.get("/api/rig").status_code == 401
    other = service.client("admin").post("/api/tokens", json={"name": "temp2", "role": "viewer"}).json()["token"]
    with httpx.Client(base_url=service.url, headers={"Authorization": f"Bearer {other}"}) as temp2:
        assert temp2.get("/api/rig").status_code == 200
        assert service.client("admin").delete("/api/tokens/temp2").status_code == 200     # through the API
        assert temp2.get("/api/rig").status_code == 401                                      # at once

"""The store on PostgreSQL (`rig serve --db postgresql+psycopg://...`, what a lab runs): the migrations,
and a real service keeping its history, tokens and queue there across a restart and a SIGKILL.

A private cluster per test (tests/service/postgres.py). CI installs the server (tools/install-system-deps)
and psycopg (the dev extra); there a missing one is a failure, elsewhere a skip that says what to install.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest
from sqlalchemy import inspect

from rig.service.store import downgrade, make_engine, migrate
from tests.service.postgres import postgres_cluster, unavailable_reason
from tests.service.server import ROOT, start_service, wait_job, wait_ready

pytestmark = [pytest.mark.system, pytest.mark.slow]

SHORT = ["trajectory.duration_s=0.5"]


@pytest.fixture
def postgres_url() -> Iterator[str]:
    reason = unavailable_reason()
    if reason:
        if os.environ.get("CI"):
            pytest.fail(reason)
        pytest.skip(reason)
    with postgres_cluster() as url:
        yield url


def test_migrations_on_postgresql_build_the_models_schema_and_round_trip(postgres_url: str) -> None:
    from alembic.autogenerate import compare_metadata
    from alembic.migration import MigrationContext

    from rig.service.store import Base

    engine = make_engine(postgres_url)
    migrate(engine, "0001")
    with engine.begin() as connection:   # a lab's history from the first schema
        connection.exec_driver_sql(
            "INSERT INTO jobs (kind, state, priority, moves_rig, owner, submitted_at, request, config_name, "
            "config_yaml, version) VALUES ('run', 'succeeded', 0, true, 'ann', '2026-12-01 10:00:00', '{}', 'c', "
            "'controller: {name: eq24, friction_compensation: observer}', '0.1')")
    migrate(engine)
    with engine.connect() as connection:
        assert connection.exec_driver_sql("SELECT owner, controller FROM jobs").all() == [("ann", "eq24 + observer")]
        assert compare_metadata(MigrationContext.configure(connection), Base.metadata) == []
    downgrade(engine, "base")
    assert set(inspect(engine).get_table_names()) == {"alembic_version"}
    migrate(engine)
    assert {"jobs", "job_events", "tokens", "artifacts", "figures", "audit", "rig_state"} <= set(inspect(engine).get_table_names())
    engine.dispose()


def test_a_service_on_postgresql_keeps_history_tokens_and_queue(postgres_url: str, tmp_path: Path) -> None:
    service = start_service(tmp_path / "data", ROOT / "configs" / "paper.yaml", db=postgres_url)
    try:
        assert not (tmp_path / "data" / "rig.db").exists()        # nothing in SQLite beside it
        submitter, operator = service.client("submitter"), service.client("operator")
        job = submitter.post("/api/jobs", json={"kind": "simulate", "set": SHORT}).json()
        done = wait_job(submitter, job["id"], ("succeeded", "failed", "error"), timeout_s=180)
        assert done["state"] == "succeeded" and done["summary"]["max_abs_error_m"] > 0, done
        queued = operator.post("/api/jobs", json={"kind": "run", "duration_s": 1}).json()   # --no-rig: waits
        service.kill()
        service.restart()
        wait_ready(service)
        submitter = service.client("submitter")
        kept = submitter.get(f"/api/jobs/{job['id']}").json()
        assert kept["state"] == "succeeded" and kept["summary"] == done["summary"]
        assert "simulate.mcap" in {a["name"] for a in kept["artifacts"]}
        assert service.client("operator").get(f"/api/jobs/{queued['id']}").json()["state"] == "queued"
        points = submitter.get("/api/figures", params={"key": "max_abs_error_m"}).json()["points"]
        assert [p["job"] for p in points] == [job["id"]]
        assert len(submitter.get("/api/jobs").json()["jobs"]) == 2
        assert submitter.get("/api/audit").status_code in (200, 403)   # a token read back from PostgreSQL
    finally:
        service.stop()

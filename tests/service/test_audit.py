"""The audit middleware (pure ASGI): a row per state-changing request, before its answer, a stop's after
its answer, a request that failed inside as 500, reads not at all."""

from __future__ import annotations

import time
import warnings

from sqlalchemy import select

from rig.service import auth
from rig.service.app import create_app
from rig.service.scheduler import Settings
from rig.service.store import Audit, open_store
from tests.service.server import ROOT

with warnings.catch_warnings():
    warnings.simplefilter("ignore")   # starlette's about httpx2: the test client is the same
    from fastapi.testclient import TestClient


def test_every_mutating_request_is_audited_a_failure_as_500_and_a_stop_after_its_answer(tmp_path) -> None:
    url = f"sqlite:///{tmp_path / 'rig.db'}"
    _, sessions = open_store(url)
    with sessions() as session:
        token = auth.add_token(session, "olga", "operator")
    settings = Settings(config_path=ROOT / "configs" / "paper.yaml", data_dir=tmp_path, workdir=ROOT,
                        health_checks=False)
    app = create_app(settings, url, version="test")

    @app.post("/api/boom")
    def boom() -> None:
        raise RuntimeError("a bug in a handler")

    app.router.routes.insert(0, app.router.routes.pop())   # ahead of the pages' mount at /

    headers = {"Authorization": f"Bearer {token}"}
    with TestClient(app, raise_server_exceptions=False) as client:
        assert client.get("/api/rig", headers=headers).status_code == 200
        assert client.post("/api/boom", headers=headers).status_code == 500
        assert client.post("/api/rig/estop").status_code == 401
        stop = client.post("/api/rig/estop", headers=headers)
        assert stop.status_code == 200 and stop.json()["stopped"] == [] and stop.json()["safe"] is True
        assert client.get("/api/rig", headers=headers).json()["state"] == "fault"   # latched before the answer
        rows: list[tuple[str, str, int]] = []
        for _ in range(100):   # the stop's row comes after its answer
            with sessions() as session:
                rows = [(r.who, r.path, r.status) for r in session.scalars(select(Audit).order_by(Audit.id))]
            if len(rows) == 3:
                break
            time.sleep(0.02)
    assert rows == [("-", "/api/boom", 500), ("-", "/api/rig/estop", 401), ("olga", "/api/rig/estop", 200)]

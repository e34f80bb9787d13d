"""The store's migrations: an empty database to head, down to nothing and back up."""

from __future__ import annotations

from sqlalchemy import inspect

from rig.service import auth
from rig.service.store import downgrade, make_engine, migrate, open_store


def test_empty_to_head_downgrade_and_upgrade_round_trip(tmp_path) -> None:
    url = f"sqlite:///{tmp_path / 'rig.db'}"
    engine = make_engine(url)
    migrate(engine)
    tables = set(inspect(engine).get_table_names())
    assert {"jobs", "tokens", "artifacts", "figures", "audit", "rig_state", "alembic_version"} <= tables
    with engine.connect() as connection:
        assert connection.exec_driver_sql("PRAGMA journal_mode").scalar() == "wal"
    downgrade(engine, "base")
    assert set(inspect(engine).get_table_names()) == {"alembic_version"}
    migrate(engine)
    assert "jobs" in inspect(engine).get_table_names()


def test_tokens_are_kept_hashed_and_revoked_ones_refused(tmp_path) -> None:
    _, sessions = open_store(f"sqlite:///{tmp_path / 'rig.db'}")
    with sessions() as session:
        token = auth.add_token(session, "ci", "submitter")
        row = auth.token_for(session, token)
        assert row is not None and row.role == "submitter" and token not in row.token_hash
        assert auth.token_for(session, token + "x") is None
        auth.revoke_token(session, "ci")
        assert auth.token_for(session, token) is None
        assert auth.add_token(session, "ci", "viewer")   # the name is free again

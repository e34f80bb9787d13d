"""The store's migrations: an empty database to head, down to nothing and back up."""

from __future__ import annotations

from sqlalchemy import inspect, select

from rig.service import auth
from rig.service.store import Token, downgrade, make_engine, migrate, open_store


def test_empty_to_head_downgrade_and_upgrade_round_trip(tmp_path) -> None:
    url = f"sqlite:///{tmp_path / 'rig.db'}"
    engine = make_engine(url)
    migrate(engine)
    tables = set(inspect(engine).get_table_names())
    assert {"jobs", "job_events", "tokens", "artifacts", "figures", "audit", "rig_state", "alembic_version"} <= tables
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
        assert auth.token_for(session, token) == ("ci", "submitter")
        stored = session.scalar(select(Token.token_hash).where(Token.name == "ci"))
        assert stored == auth.hash_token(token) and token not in stored
        assert auth.token_for(session, token + "x") is None
        auth.revoke_token(session, "ci")
        assert auth.token_for(session, token) is None
        assert auth.add_token(session, "ci", "viewer")   # the name is free again


def test_the_migrations_build_exactly_the_models_schema(tmp_path) -> None:
    """A model changed without a migration (or the reverse) is caught here, not in a lab's database."""
    from alembic.autogenerate import compare_metadata
    from alembic.migration import MigrationContext

    from rig.service.store import Base

    engine = make_engine(f"sqlite:///{tmp_path / 'rig.db'}")
    migrate(engine)
    with engine.connect() as connection:
        assert compare_metadata(MigrationContext.configure(connection), Base.metadata) == []


def test_a_database_of_the_first_schema_keeps_its_history_through_the_upgrade(tmp_path) -> None:
    engine = make_engine(f"sqlite:///{tmp_path / 'rig.db'}")
    migrate(engine, "0001")
    with engine.begin() as connection:
        connection.exec_driver_sql(
            "INSERT INTO jobs (kind, state, priority, moves_rig, owner, submitted_at, request, config_name, "
            "config_yaml, version) VALUES ('run', 'succeeded', 0, 1, 'ann', '2026-12-01 10:00:00', '{}', 'c', '', '0.1')")
    assert "job_events" not in inspect(engine).get_table_names()
    migrate(engine)
    with engine.connect() as connection:
        assert connection.exec_driver_sql("SELECT owner FROM jobs").scalars().all() == ["ann"]
    assert "job_events" in inspect(engine).get_table_names()
    downgrade(engine, "0001")
    assert "job_events" not in inspect(engine).get_table_names()


def test_the_rig_row_made_by_another_thread_first_is_no_error(tmp_path) -> None:
    """The rig's row is made on first use; a poll and the scheduler's thread may both find it missing.
    The one that commits second reads the other's row (it once answered that poll 500, UNIQUE rig_state.id)."""
    from sqlalchemy import event

    from rig.service.scheduler import Scheduler
    from rig.service.store import RigState

    _, sessions = open_store(f"sqlite:///{tmp_path / 'rig.db'}")
    with sessions() as late:
        def another_thread_first(_session) -> None:
            if late.info.setdefault("raced", False):
                return
            late.info["raced"] = True
            with sessions() as first:
                first.add(RigState(id=1, fault="made by the other"))
                first.commit()

        event.listen(late, "before_commit", another_thread_first)
        row = Scheduler._rig_row(late)
    assert row.fault == "made by the other"

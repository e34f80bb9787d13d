"""Alembic's environment for the service's store: the engine comes from rig.service.store (never an ini file)."""

from alembic import context

from rig.service.store import Base

config = context.config
engine = config.attributes["engine"]
with engine.connect() as connection:
    context.configure(connection=connection, target_metadata=Base.metadata, render_as_batch=True)
    with context.begin_transaction():
        context.run_migrations()
    connection.commit()

"""job events (what a job's loop and the service said while it ran); a job's controller (its law and
friction compensation), filled in for the jobs already kept from the config each ran with

Revision ID: 0002
Revises: 0001
"""
import sqlalchemy as sa
from alembic import op

revision = '0002'
down_revision = '0001'
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table('job_events',
    sa.Column('id', sa.Integer(), nullable=False),
    sa.Column('job_id', sa.Integer(), nullable=False),
    sa.Column('at', sa.DateTime(), nullable=False),
    sa.Column('t_s', sa.Float(), nullable=True),
    sa.Column('level', sa.String(length=10), nullable=False),
    sa.Column('kind', sa.String(length=50), nullable=False),
    sa.Column('message', sa.Text(), nullable=False),
    sa.ForeignKeyConstraint(['job_id'], ['jobs.id'], ),
    sa.PrimaryKeyConstraint('id')
    )
    with op.batch_alter_table('job_events', schema=None) as batch_op:
        batch_op.create_index(batch_op.f('ix_job_events_job_id'), ['job_id'], unique=False)
    with op.batch_alter_table('jobs', schema=None) as batch_op:
        batch_op.add_column(sa.Column('controller', sa.String(length=100), server_default='', nullable=False))
    _fill_controllers()


def _fill_controllers() -> None:
    import yaml

    connection = op.get_bind()
    for job_id, text in connection.execute(sa.text("SELECT id, config_yaml FROM jobs")).all():
        try:
            law = (yaml.safe_load(text or "") or {}).get("controller") or {}
        except yaml.YAMLError:
            continue
        if not isinstance(law, dict) or not law.get("name"):
            continue
        compensation = law.get("friction_compensation")
        name = str(law["name"]) + (f" + {'paper' if compensation is True else compensation}" if compensation else "")
        connection.execute(sa.text("UPDATE jobs SET controller = :c WHERE id = :i"), {"c": name[:100], "i": job_id})


def downgrade() -> None:
    with op.batch_alter_table('jobs', schema=None) as batch_op:
        batch_op.drop_column('controller')
    with op.batch_alter_table('job_events', schema=None) as batch_op:
        batch_op.drop_index(batch_op.f('ix_job_events_job_id'))
    op.drop_table('job_events')

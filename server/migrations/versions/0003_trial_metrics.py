"""trial metrics table and the demo flag of studies

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-16 08:00:00

``trial_metrics`` holds the ``tgld.metrics`` of each trial (computed when a
live trial ends; ``tgld export --recompute-metrics`` fills it for trials
stored before). ``studies.is_demo`` flags the demo study of ``tgld serve``
(named ``demo``), which the export leaves out unless ``--include-demo``.
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "trial_metrics",
        sa.Column("trial_id", sa.String(length=32), sa.ForeignKey("trials.id"), primary_key=True),
        sa.Column("metrics", sa.JSON(), nullable=False),
        sa.Column("final_p_j", sa.Float(), nullable=True),
        sa.Column("final_p_j_raw", sa.Float(), nullable=True),
        sa.Column("end_tick", sa.Integer(), nullable=False),
        sa.Column("computed_at", sa.DateTime(timezone=True), nullable=False),
    )
    # A plain ADD COLUMN (SQLite can add a NOT NULL column with a default): a batch copy of the studies
    # table would have to drop it under the sessions' and participants' foreign keys.
    op.add_column("studies", sa.Column("is_demo", sa.Boolean(), nullable=False, server_default=sa.false()))
    op.execute("UPDATE studies SET is_demo = TRUE WHERE name = 'demo'")


def downgrade() -> None:
    with op.batch_alter_table("studies", schema=None) as batch_op:
        batch_op.drop_column("is_demo")
    op.drop_table("trial_metrics")

"""the writer's quarantine of rows it can never store

Revision ID: 0007_writer_quarantine
Revises: 0003
Create Date: 2026-12-17 17:45:00

``writer_quarantine`` keeps each queued row the batched writer could not
write on its own (an integrity error, a value the driver cannot bind), as
JSON text with its error, so the rest of its batch is written and nothing is
silently dropped (``server.persistence``). A new table only: additive.
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0007_writer_quarantine"
down_revision = "0003"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "writer_quarantine",
        sa.Column("id", sa.BigInteger().with_variant(sa.Integer(), "sqlite"), primary_key=True, autoincrement=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("table_name", sa.String(length=64), nullable=False),
        sa.Column("operation", sa.String(length=16), nullable=False),
        sa.Column("row_pk", sa.String(length=64), nullable=True),
        sa.Column("row_json", sa.Text(), nullable=False),
        sa.Column("error", sa.Text(), nullable=False),
    )


def downgrade() -> None:
    op.drop_table("writer_quarantine")

"""the page load (connection id) of every input message

Revision ID: 0006_input_connections
Revises: 0003
Create Date: 2026-12-17 18:00:00

``inputs.connection_id`` names the page load that sent a message (the page
draws it once per load and sends it with its websocket; reconnects of one
page keep it). ``seq`` counts up within it, so (connection_id, seq) orders
the inputs without the receive times. Rows stored before have none (NULL).
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0006_input_connections"
down_revision = "0005_admin_auth"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.add_column("inputs", sa.Column("connection_id", sa.String(length=64), nullable=True))
    op.create_index("ix_inputs_connection_id", "inputs", ["connection_id"])


def downgrade() -> None:
    op.drop_index("ix_inputs_connection_id", table_name="inputs")
    with op.batch_alter_table("inputs") as batch:
        batch.drop_column("connection_id")

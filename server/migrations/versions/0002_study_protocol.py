"""study protocol: participant index, protocol snapshot and steps, gamma sources, trial steps and trust groups

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-12 19:20:00

Sessions created before this migration get their ``participant_index`` from
their creation order within the study (the same rule new sessions follow);
their protocol snapshot stays empty until they are next loaded, when the
server snapshots the protocol it runs with (see docs/protocol_server.md).
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("sessions", schema=None) as batch_op:
        batch_op.add_column(sa.Column("participant_index", sa.Integer(), nullable=True))
        batch_op.add_column(sa.Column("protocol_id", sa.String(length=64), nullable=True))
        batch_op.add_column(sa.Column("protocol_version", sa.Integer(), nullable=True))
        batch_op.add_column(sa.Column("protocol_snapshot", sa.Text(), nullable=True))
        batch_op.add_column(sa.Column("steps", sa.JSON(), nullable=True))
        batch_op.add_column(sa.Column("gamma_scale", sa.Float(), nullable=True))
        batch_op.add_column(sa.Column("gamma_refined", sa.Float(), nullable=True))
        batch_op.add_column(sa.Column("gamma_source", sa.String(length=16), nullable=False, server_default="default"))
        batch_op.add_column(sa.Column("style_label", sa.String(length=32), nullable=True))
    # Creation order within the study, 0-based: the rule new sessions follow.
    op.execute(
        "UPDATE sessions SET participant_index = (SELECT COUNT(*) FROM sessions AS s2 "
        "WHERE s2.study_id = sessions.study_id AND s2.id < sessions.id)"
    )
    with op.batch_alter_table("sessions", schema=None) as batch_op:
        batch_op.alter_column("participant_index", existing_type=sa.Integer(), nullable=False)
        batch_op.alter_column("gamma_source", existing_type=sa.String(length=16), server_default=None)
        batch_op.create_unique_constraint("uq_sessions_study_participant_index", ["study_id", "participant_index"])

    with op.batch_alter_table("trials", schema=None) as batch_op:
        batch_op.add_column(sa.Column("step_index", sa.Integer(), nullable=True))
        batch_op.add_column(sa.Column("step_key", sa.String(length=64), nullable=True))
        batch_op.add_column(sa.Column("kind", sa.String(length=16), nullable=True))
        batch_op.add_column(sa.Column("block", sa.Integer(), nullable=True))
        batch_op.add_column(sa.Column("trial_in_block", sa.Integer(), nullable=True))
        batch_op.add_column(sa.Column("attempt", sa.Integer(), nullable=False, server_default="1"))
        batch_op.add_column(sa.Column("gamma_source", sa.String(length=16), nullable=True))
        batch_op.add_column(sa.Column("style_label", sa.String(length=32), nullable=True))
        batch_op.add_column(sa.Column("trust_score_normalised", sa.Float(), nullable=True))
        batch_op.add_column(sa.Column("trust_group", sa.String(length=8), nullable=True))
    with op.batch_alter_table("trials", schema=None) as batch_op:
        batch_op.alter_column("attempt", existing_type=sa.Integer(), server_default=None)

    with op.batch_alter_table("responses", schema=None) as batch_op:
        batch_op.add_column(sa.Column("instrument_version", sa.Integer(), nullable=True))
        batch_op.add_column(sa.Column("step_key", sa.String(length=64), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("responses", schema=None) as batch_op:
        batch_op.drop_column("step_key")
        batch_op.drop_column("instrument_version")
    with op.batch_alter_table("trials", schema=None) as batch_op:
        for name in (
            "trust_group",
            "trust_score_normalised",
            "style_label",
            "gamma_source",
            "attempt",
            "trial_in_block",
            "block",
            "kind",
            "step_key",
            "step_index",
        ):
            batch_op.drop_column(name)
    with op.batch_alter_table("sessions", schema=None) as batch_op:
        batch_op.drop_constraint("uq_sessions_study_participant_index", type_="unique")
        for name in (
            "style_label",
            "gamma_source",
            "gamma_refined",
            "gamma_scale",
            "steps",
            "protocol_snapshot",
            "protocol_version",
            "protocol_id",
            "participant_index",
        ):
            batch_op.drop_column(name)

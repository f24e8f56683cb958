"""studies as records, unique participant codes, test sessions, the step clock and the audit log

Revision ID: 0004_studies
Revises: 0007_writer_quarantine (re-chained after main's 0007, which came first)
Create Date: 2026-12-17 17:40:00

Studies get a description, a target N, the protocol snapshot their new sessions follow and its
counterbalancing scheme. A study made before this migration takes the snapshot of its first
session (when it has one; else the server snapshots its protocol at the study's next use).

A participant code now has at most one session in its study (``uq_sessions_participant``). A code
that already had several sessions keeps its first one; each later session moves to a new
participant ``CODE-2``, ``CODE-3``, ... (the lowest suffix free in the study), so nothing is lost
and the export shows which sessions were repeats. ``sessions.step_started_at`` of an existing
session is its ``updated_at`` (the last change we know of).
"""

from __future__ import annotations

import json

import sqlalchemy as sa
from alembic import op

revision = "0004_studies"
down_revision = "0007_writer_quarantine"
branch_labels = None
depends_on = None


def upgrade() -> None:
    # Plain ADD COLUMNs on studies (see 0003: a batch copy would drop it under its foreign keys).
    op.add_column("studies", sa.Column("description", sa.Text(), nullable=False, server_default=""))
    op.add_column("studies", sa.Column("target_n", sa.Integer(), nullable=True))
    op.add_column("studies", sa.Column("protocol_id", sa.String(length=64), nullable=True))
    op.add_column("studies", sa.Column("protocol_version", sa.Integer(), nullable=True))
    op.add_column("studies", sa.Column("protocol_snapshot", sa.Text(), nullable=True))
    op.add_column("studies", sa.Column("counterbalancing", sa.String(length=16), nullable=True))
    op.add_column("sessions", sa.Column("is_test", sa.Boolean(), nullable=False, server_default=sa.false()))
    op.add_column("sessions", sa.Column("step_started_at", sa.DateTime(timezone=True), nullable=True))
    op.execute("UPDATE sessions SET step_started_at = updated_at")

    if not op.get_context().as_sql:  # rendering SQL offline (no rows to read): the data steps need a database
        conn = op.get_bind()
        _snapshot_studies(conn)
        _split_repeated_codes(conn)

    with op.batch_alter_table("sessions", schema=None) as batch_op:
        batch_op.create_unique_constraint("uq_sessions_participant", ["participant_id"])

    op.create_table(
        "audit_log",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("actor", sa.String(length=64), nullable=False),
        sa.Column("action", sa.String(length=32), nullable=False),
        sa.Column("study_id", sa.Integer(), nullable=True),
        sa.Column("session_id", sa.Integer(), nullable=True),
        sa.Column("participant_code", sa.String(length=64), nullable=True),
        sa.Column("trial_id", sa.String(length=32), nullable=True),
        sa.Column("detail", sa.Text(), nullable=False),
    )
    op.create_index("ix_audit_log_at", "audit_log", ["at"])
    op.create_index("ix_audit_log_study_id", "audit_log", ["study_id"])


def _snapshot_studies(conn: sa.Connection) -> None:
    """Each study's protocol: its first session's snapshot."""
    for study_id, snapshot in conn.execute(
        sa.text(
            "SELECT s.study_id, s.protocol_snapshot FROM sessions AS s WHERE s.protocol_snapshot IS NOT NULL "
            "AND s.id = (SELECT MIN(s2.id) FROM sessions AS s2 WHERE s2.study_id = s.study_id "
            "AND s2.protocol_snapshot IS NOT NULL)"
        )
    ).all():
        data = json.loads(snapshot)
        conn.execute(
            sa.text(
                "UPDATE studies SET protocol_snapshot = :snap, protocol_id = :pid, protocol_version = :pv, "
                "counterbalancing = :cb WHERE id = :sid"
            ),
            {
                "snap": snapshot,
                "pid": data.get("id"),
                "pv": data.get("version"),
                "cb": ((data.get("blocks") or {}).get("order") or {}).get("scheme"),
                "sid": study_id,
            },
        )


def _split_repeated_codes(conn: sa.Connection) -> None:
    """Later sessions of a code move to new participants CODE-2, CODE-3, ... of the same study."""
    repeated = conn.execute(
        sa.text("SELECT participant_id FROM sessions GROUP BY participant_id HAVING COUNT(*) > 1")
    ).all()
    for (participant_id,) in repeated:
        study_id, code = conn.execute(
            sa.text("SELECT study_id, code FROM participants WHERE id = :p"), {"p": participant_id}
        ).one()
        later = conn.execute(
            sa.text("SELECT id FROM sessions WHERE participant_id = :p ORDER BY id"), {"p": participant_id}
        ).all()[1:]
        taken = {
            c for (c,) in conn.execute(sa.text("SELECT code FROM participants WHERE study_id = :s"), {"s": study_id})
        }
        k = 2
        for (session_id,) in later:
            while f"{code}-{k}"[:64] in taken:
                k += 1
            new_code = f"{code}-{k}"[:64]
            taken.add(new_code)
            conn.execute(
                sa.text("INSERT INTO participants (study_id, code, created_at) VALUES (:s, :c, CURRENT_TIMESTAMP)"),
                {"s": study_id, "c": new_code},
            )
            new_id = conn.execute(
                sa.text("SELECT id FROM participants WHERE study_id = :s AND code = :c"), {"s": study_id, "c": new_code}
            ).scalar_one()
            conn.execute(
                sa.text("UPDATE sessions SET participant_id = :n WHERE id = :i"), {"n": new_id, "i": session_id}
            )


def downgrade() -> None:
    op.drop_index("ix_audit_log_study_id", table_name="audit_log")
    op.drop_index("ix_audit_log_at", table_name="audit_log")
    op.drop_table("audit_log")
    with op.batch_alter_table("sessions", schema=None) as batch_op:
        batch_op.drop_constraint("uq_sessions_participant", type_="unique")
        batch_op.drop_column("step_started_at")
        batch_op.drop_column("is_test")
    with op.batch_alter_table("studies", schema=None) as batch_op:
        for name in (
            "counterbalancing",
            "protocol_snapshot",
            "protocol_version",
            "protocol_id",
            "target_n",
            "description",
        ):
            batch_op.drop_column(name)

"""admin login sessions and API tokens

Revision ID: 0005_admin_auth
Revises: 0007_writer_quarantine (re-chained after main merged writer's 0007; was 0003)
Create Date: 2026-12-17 17:30:00

``admin_sessions`` holds the logged-in admin browsers (the SHA-256 of the
session cookie, its CSRF token, expiry and logout time); ``admin_api_tokens``
the bearer tokens admins make for scripts (their SHA-256, never the token).
Additive: two new tables (``server.auth``).
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0005_admin_auth"
down_revision = "0004_studies"
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "admin_sessions",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("token_sha256", sa.String(length=64), nullable=False, unique=True),
        sa.Column("csrf_token", sa.String(length=64), nullable=False),
        sa.Column("username", sa.String(length=64), nullable=False),
        sa.Column("client", sa.String(length=64), nullable=True),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("expires_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("revoked_at", sa.DateTime(timezone=True), nullable=True),
    )
    op.create_table(
        "admin_api_tokens",
        sa.Column("id", sa.Integer(), primary_key=True),
        sa.Column("name", sa.String(length=64), nullable=False),
        sa.Column("token_sha256", sa.String(length=64), nullable=False, unique=True),
        sa.Column("prefix", sa.String(length=16), nullable=False),
        sa.Column("created_by", sa.String(length=64), nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("expires_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("revoked_at", sa.DateTime(timezone=True), nullable=True),
        sa.Column("last_used_at", sa.DateTime(timezone=True), nullable=True),
    )


def downgrade() -> None:
    op.drop_table("admin_api_tokens")
    op.drop_table("admin_sessions")

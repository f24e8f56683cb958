"""the parts of the final raw p_j in trial_metrics

Revision ID: 0008_trust_evidence_parts
Revises: 0006_input_connections
Create Date: 2026-12-25 10:00:00

Beside ``final_p_j_raw``, the evidence e = (m + lambda u) / (1 + lambda) of the trust estimator, its
parts: ``final_trust_evidence_mean`` (m, the mean of eq. 15 over the interaction), ``final_trust_steadiness``
(u = W0 / (W0 + W)) and ``final_trust_updates`` (n, the interaction updates behind m), so that
``tgld calibrate-trust --steadiness-weight`` can choose lambda on a study's own questionnaire data.
Nullable columns only: additive; trials stored before hold NULL (their decisions did not record the parts).
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0008_trust_evidence_parts"
down_revision = "0006_input_connections"
branch_labels = None
depends_on = None


def upgrade() -> None:
    # Plain ADD COLUMNs (nullable): a batch copy of trial_metrics is not needed to add them.
    op.add_column("trial_metrics", sa.Column("final_trust_evidence_mean", sa.Float(), nullable=True))
    op.add_column("trial_metrics", sa.Column("final_trust_steadiness", sa.Float(), nullable=True))
    op.add_column("trial_metrics", sa.Column("final_trust_updates", sa.Integer(), nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("trial_metrics", schema=None) as batch_op:
        batch_op.drop_column("final_trust_updates")
        batch_op.drop_column("final_trust_steadiness")
        batch_op.drop_column("final_trust_evidence_mean")

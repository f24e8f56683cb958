"""Whether an export now would be complete: it refuses while rows wait behind a failed flush, and warns
about rows the writer quarantined (docs/protocol_server.md, "Failure handling").

An export reads the database. A row that a writer still holds because its last flush failed (the
database is read-only, full or unreachable) is not there yet, so an export now would be stale without
saying so: it is refused (``UnwrittenRowsError``; a 503 on the API, exit code 3 in the CLI) until the
rows are written. Rows in ``writer_quarantine`` can never be written to their table; the export goes
ahead and says so (the ``X-TGLD-Export-Warning`` header, a note in the CLI's output).
"""

from __future__ import annotations

from collections.abc import Iterable

from sqlalchemy import Engine, func, select

from server.models import WriterQuarantineRow
from server.persistence import WriterHealth
from tgld.errors import TgldError

WARNING_HEADER = "X-TGLD-Export-Warning"
"""Response header of an export that is complete except for quarantined rows."""


class UnwrittenRowsError(TgldError):
    """Rows wait in a writer behind a failed flush: an export now would miss them."""


def refuse_if_unwritten(healths: Iterable[WriterHealth]) -> None:
    """Raise ``UnwrittenRowsError`` when any writer holds rows behind a failed flush."""
    failing = [h for h in healths if h.flush_failing]
    if not failing:
        return
    rows = sum(h.pending_rows for h in failing)
    raise UnwrittenRowsError(
        f"{rows} rows are not yet in the database because writing them failed "
        f"({failing[0].last_error}); an export now would miss them. They are kept and written once "
        "the database accepts writes again (see /healthz); export then."
    )


def quarantine_warning(engine: Engine) -> str | None:
    """A one-line note when ``writer_quarantine`` holds rows (they are in no export table), else None."""
    with engine.connect() as conn:
        n = conn.scalar(select(func.count()).select_from(WriterQuarantineRow)) or 0
    if n == 0:
        return None
    return (
        f"{n} rows could not be stored in their tables and are kept in the writer_quarantine table "
        "(docs/protocol_server.md, Failure handling); this export does not include them"
    )


def checked_headers(engine: Engine, healths: Iterable[WriterHealth]) -> dict[str, str]:
    """The extra response headers of an export now: refused (``UnwrittenRowsError``) behind a failed flush,
    ``WARNING_HEADER`` with quarantined rows, none otherwise."""
    refuse_if_unwritten(healths)
    warning = quarantine_warning(engine)
    return {} if warning is None else {WARNING_HEADER: warning}

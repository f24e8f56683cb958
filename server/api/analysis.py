"""The analysis page of ``/admin``: the tables and figures of ``tgld analyze`` for one study, from the same code.

Every route needs the admin's HTTP Basic login. The study's rows are the export's
(``server.analysis_source.database_trials``), analysed by ``tgld.analysis`` and drawn by
``tgld.figures``, exactly as ``tgld analyze --database-url URL --study NAME`` does.

- ``GET /admin/analysis``: the page (``web_ui/static/analysis.html``);
- ``GET /api/admin/analysis/studies``: the studies with trials;
- ``GET /api/admin/analysis/studies/{study}``: every table as JSON, or ``ok: false`` and a message
  when the study cannot be analysed (too few trials, one condition, ...);
- ``GET /api/admin/analysis/studies/{study}/tables/{name}.csv``: one table;
- ``GET /api/admin/analysis/studies/{study}/figures/{name}.{png|svg|csv}``: one figure, or its data.

One analysis per study and content is kept (the last few), so the page's figures do not read
the decisions table once each: the key is the study's trials rows themselves, so a finished or
new trial makes a new analysis.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass

from fastapi import APIRouter, Depends, HTTPException
from fastapi.responses import FileResponse, Response
from pydantic import BaseModel

from server.analysis_source import AnalysisRun, csv_text, database_source, database_trials, json_safe, run_analysis
from server.deps import ManagerDep, StateDep, require_admin
from server.schemas import error_responses
from tgld.analysis import AnalysisInputError

router = APIRouter(tags=["admin"], dependencies=[Depends(require_admin)], responses=error_responses(401, 404))

CACHE_SIZE = 4
"""Analyses kept (one per study and content)."""
BOOTSTRAP_SEED = 0
"""Seed of the bootstrap interval: the page shows what ``tgld analyze`` shows with its default seed."""

PAGE_LEFT_OUT = ("pj_over_time",)
"""Tables the page links to as CSV without showing them."""

_cache: OrderedDict[tuple[str, int], AnalysisRun] = OrderedDict()
_cache_lock = threading.Lock()
_draw_lock = threading.Lock()
"""matplotlib's pyplot state is not thread-safe; the routes run in a thread pool."""


class StudiesOut(BaseModel):
    """The studies with trials."""

    studies: list[str]


class AnalysisOut(BaseModel):
    """One study's analysis, or why there is none."""

    study: str
    ok: bool
    message: str
    pairing: str = ""
    tables: dict[str, list[dict[str, object]]] = {}
    """Every table but ``pj_over_time`` (one row per decision: too long for the page; see ``table_names``)."""
    table_names: list[str] = []
    """Every table, each downloadable as CSV."""
    figures: list[str] = []
    notes: list[str] = []
    n_trials: int = 0
    n_left_out: int = 0


@dataclass(frozen=True, slots=True)
class _Failed:
    message: str


def _analysis(study: str, state: StateDep, manager: ManagerDep) -> AnalysisRun | _Failed:
    manager.flush_all()  # the worker processes' buffers too, as the export does
    try:
        rows = database_trials(state.engine, study)
        key = (study, hash(repr(rows)))
        with _cache_lock:
            hit = _cache.get(key)
            if hit is not None:
                _cache.move_to_end(key)
                return hit
        run = run_analysis(database_source(state.engine, study, rows), seed=BOOTSTRAP_SEED)
    except AnalysisInputError as err:
        return _Failed(str(err))
    with _cache_lock:
        _cache[key] = run
        while len(_cache) > CACHE_SIZE:
            _cache.popitem(last=False)
    return run


def _ok(run: AnalysisRun | _Failed) -> AnalysisRun:
    if isinstance(run, _Failed):
        raise HTTPException(status_code=422, detail=run.message)
    return run


@router.get("/admin/analysis", include_in_schema=False)
def analysis_page() -> FileResponse:
    """The analysis page."""
    from web_ui.viser_client import STATIC_DIR

    path = STATIC_DIR / "analysis.html"
    if not path.is_file():
        raise HTTPException(status_code=503, detail="the analysis page is not installed (web_ui/static)")
    return FileResponse(path, media_type="text/html", headers={"Cache-Control": "no-store"})


@router.get("/api/admin/analysis/studies", response_model=StudiesOut)
def list_studies(state: StateDep, manager: ManagerDep) -> StudiesOut:
    """Every study with at least one trials row in the export."""
    from server.analysis_source import study_names

    manager.flush_all()
    return StudiesOut(studies=study_names(state.engine))


@router.get("/api/admin/analysis/studies/{study}", response_model=AnalysisOut)
def study_analysis(study: str, state: StateDep, manager: ManagerDep) -> AnalysisOut:
    """Every table of the study's analysis (JSON-safe: NaN is null, inf is "inf"), or the reason there is none."""
    from tgld.figures import FIGURES

    run = _analysis(study, state, manager)
    if isinstance(run, _Failed):
        return AnalysisOut(study=study, ok=False, message=run.message)
    a = run.analysis
    return AnalysisOut(
        study=study,
        ok=True,
        message="",
        pairing=a.pairing.description,
        tables=json_safe({k: v for k, v in a.tables().items() if k not in PAGE_LEFT_OUT}),
        table_names=list(a.tables()),
        figures=list(FIGURES),
        notes=a.notes,
        n_trials=a.n_trials,
        n_left_out=a.n_left_out,
    )


def _csv(text: str, filename: str) -> Response:
    return Response(text, media_type="text/csv", headers={"Content-Disposition": f'attachment; filename="{filename}"'})


def _safe_name(study: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in study)


@router.get("/api/admin/analysis/studies/{study}/tables/{name}.csv")
def study_table(study: str, name: str, state: StateDep, manager: ManagerDep) -> Response:
    """One table of the study's analysis as CSV."""
    a = _ok(_analysis(study, state, manager)).analysis
    tables = a.tables()
    if name not in tables:
        raise HTTPException(status_code=404, detail=f"no table {name!r}; choose one of {sorted(tables)}")
    return _csv(csv_text(tables[name]), f"{_safe_name(study)}_{name}.csv")


@router.get("/api/admin/analysis/studies/{study}/figures/{name}.{fmt}")
def study_figure(study: str, name: str, fmt: str, state: StateDep, manager: ManagerDep) -> Response:
    """One figure of the study's analysis as PNG or SVG, or the data it draws as CSV."""
    from tgld.figures import FIGURES, FORMATS, figure_bytes, figure_rows, make_figure

    if name not in FIGURES:
        raise HTTPException(status_code=404, detail=f"no figure {name!r}; choose one of {sorted(FIGURES)}")
    if fmt not in (*FORMATS, "csv"):
        raise HTTPException(status_code=404, detail=f"figure format {fmt!r}: choose png, svg or csv")
    run = _ok(_analysis(study, state, manager))
    trials = run.prepared.trials
    filename = f"{_safe_name(study)}_{name}.{fmt}"
    if fmt == "csv":
        return _csv(csv_text(figure_rows(name, trials, run.analysis)), filename)
    with _draw_lock:
        body = figure_bytes(make_figure(name, trials, run.analysis), fmt)
    media = "image/png" if fmt == "png" else "image/svg+xml"
    return Response(body, media_type=media, headers={"Content-Disposition": f'inline; filename="{filename}"'})

"""The replay page of a stored trial (``web_ui/static/replay.*``) and the JSON timeline it draws.

- ``GET /admin/replay?trial=ID``: the page: a top-down view it draws itself, play, pause, seek, speed
  x0.5 to x4, and beside it the SV's decisions (gap, action), p_j, the HV's speed and inputs, the score;
- ``GET /api/admin/trials/{trial_id}/timeline``: the trial as columns over time (``server.replay_timeline``).

Both need the admin login (``server.deps.require_admin``).
"""

from __future__ import annotations

from dataclasses import asdict

from fastapi import APIRouter, Depends, HTTPException
from fastapi.responses import FileResponse, JSONResponse

from server.deps import ManagerDep, SessionDep, StateDep, require_admin
from server.replay_timeline import NoTimelineError, trial_timeline
from server.schemas import error_responses
from tgld.scenario import initial_world

router = APIRouter(tags=["admin"], dependencies=[Depends(require_admin)], responses=error_responses(401, 403))


@router.get("/admin/replay", include_in_schema=False)
def replay_page() -> FileResponse:
    """The replay page; the trial is its ``?trial=`` parameter."""
    from web_ui.viser_client import STATIC_DIR

    path = STATIC_DIR / "replay.html"
    if not path.is_file():
        raise HTTPException(status_code=503, detail="the replay page is not installed (web_ui/static)")
    return FileResponse(path, media_type="text/html", headers={"Cache-Control": "no-store"})


@router.get("/api/admin/trials/{trial_id}/timeline", responses=error_responses(404))
def timeline(trial_id: str, db: SessionDep, state: StateDep, manager: ManagerDep) -> JSONResponse:
    """The trial's frames, SV decisions, applied inputs and events as columns over trial time [s]."""
    manager.flush_all()  # a trial still running is shown up to now
    sizes_m = {v.vid: (v.length_m, v.width_m) for v in initial_world(state.scenario).vehicles}
    try:
        tl = trial_timeline(db, trial_id, sizes_m)
    except NoTimelineError as err:
        raise HTTPException(status_code=404, detail=str(err)) from None
    return JSONResponse(asdict(tl), headers={"Cache-Control": "no-store"})

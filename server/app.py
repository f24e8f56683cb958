"""``create_app(settings) -> FastAPI``: the wiring of settings, database, writer, runtimes and routes.

Nothing is created at import time. The lifespan migrates the database,
makes sure an admin can log in, starts the batched writer and the runtime
registry, and on shutdown (Ctrl-C included) stops every session loop, marks
running trials interrupted and flushes every buffered row before the engine
is closed.
"""

from __future__ import annotations

import gc
import logging
import threading
import time
from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager

from fastapi import FastAPI, Request
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles

from server import crud
from server.api import admin, analysis, health, participant, studies, view_proxy
from server.api import auth as auth_routes
from server.api import replay as replay_routes
from server.clock import Clock, RealClock
from server.db import make_engine, make_sessionmaker, session_scope, upgrade_head
from server.deps import AppState
from server.errors import SessionStateError, SettingsError, UnknownSessionError
from server.manager import RuntimeManager
from server.persistence import BatchWriter
from server.recovery import recover_interrupted
from server.replay import REPLAY_PORT_OFFSETS, ReplayRegistry
from server.runtime.gc_monitor import install_gc_monitor
from server.runtime.render_pump import View, ViewFactory
from server.security_headers import SecurityHeadersMiddleware
from server.settings import Settings
from server.startup import make_view_factory, runtime_env
from server.workers import WorkerPool
from tgld.errors import TgldError
from tgld.scenario import Scenario

logger = logging.getLogger(__name__)


class _SettingsViews:
    """``create_app``'s default for ``view_factory``: the views the settings ask for."""


_DEFAULT = _SettingsViews()

ReplayViewMaker = Callable[[Scenario, int], View]
"""Makes a replay's view of a scenario on a given port."""


def _replay_view_maker(settings: Settings, view_factory: ViewFactory | None | _SettingsViews) -> ReplayViewMaker | None:
    """Makes a replay's view on a given port: a ``SessionView``, or the injected factory's view (tests)."""
    if not isinstance(view_factory, _SettingsViews):
        injected = view_factory
        return None if injected is None else (lambda scenario, _port: injected(scenario))
    if not settings.enable_view or make_view_factory(0) is None:
        return None

    def on_port(scenario: Scenario, port: int) -> View:
        # The workers' way to put a view on a given port: a factory whose first view takes ``port``.
        factory = make_view_factory(port)
        assert factory is not None  # web_ui imported above
        return factory(scenario)

    return on_port


RETIRE_CHECK_S = 10.0
"""How often idle sessions are looked for (``RuntimeManager.retire_idle``) [s]."""


def _retire_idle_sessions(manager: RuntimeManager, settings: Settings, stop: threading.Event) -> None:
    while not stop.wait(RETIRE_CHECK_S):
        try:
            manager.retire_idle(time.monotonic(), settings.session_idle_retire_s, settings.abandon_after_s)
        except Exception:  # noqa: BLE001 - the next round tries again; the server must keep running
            logger.exception("retiring idle sessions failed")


def create_app(
    settings: Settings,
    *,
    clock_factory: Callable[[], Clock] = RealClock,
    view_factory: ViewFactory | None | _SettingsViews = _DEFAULT,
    autostart_runtimes: bool = True,
) -> FastAPI:
    """The app. Tests pass a fake ``clock_factory`` and ``autostart_runtimes=False`` to step loops themselves.

    Those and an injected ``view_factory`` live in this process, so they need ``session_workers="thread"``.
    """
    if settings.session_workers == "process" and (
        clock_factory is not RealClock or not autostart_runtimes or view_factory is not _DEFAULT
    ):
        raise SettingsError(
            "a fake clock, manual stepping or an injected view only works with the session loops in this process: "
            "set session_workers='thread' (TGLD_SESSION_WORKERS=thread)"
        )

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # Session loops in worker processes: this process never runs the trust model or the style classifier,
        # so it does not load them (nor torch); the spares started below check that the workers can.
        env = runtime_env(settings, models=settings.session_workers == "thread")
        scenario, study = env.scenario, env.study
        engine = make_engine(settings.database_url)
        upgrade_head(engine)
        sessions = make_sessionmaker(engine)
        with session_scope(sessions) as db:
            n = recover_interrupted(db=db, study=study)
            if n:
                logger.warning("marked %d trials interrupted that a crash left running", n)
            pw = settings.admin_password.get_secret_value() if settings.admin_password is not None else None
            generated = crud.ensure_admin(db=db, username=settings.admin_user, password=pw)
        if generated is not None:
            # Normally `tgld serve` has generated and shown it before the app starts.
            logger.warning("generated admin password for %r: %s", settings.admin_user, generated)
        writer = BatchWriter(engine, flush_interval_s=settings.flush_interval_s)
        writer.start()
        pool = None
        if settings.session_workers == "process":
            pool = WorkerPool(settings, spares=settings.worker_spares, scenario=scenario)
            pool.start(wait=True)  # a worker that cannot load the models stops the start-up here
        else:
            env.warm_up()
        if isinstance(view_factory, _SettingsViews):
            views = make_view_factory(settings.viser_port_base, settings.mirror_hz) if settings.enable_view else None
        else:
            views = view_factory
        manager = RuntimeManager(
            sessions=sessions,
            writer=writer,
            scenario=scenario,
            params=env.params,
            clock_factory=clock_factory,
            view_factory=views,
            study=study,
            trust_factory=env.trust_factory,
            style_refiner=env.style_refiner,
            gamma_policy=settings.gamma_source,
            interrupt_after_s=settings.interrupt_after_s,
            autostart=autostart_runtimes,
            runtime_factory=pool.runtime if pool is not None else None,
        )
        # Everything imported and built so far lives as long as the process: move it out of the
        # collector's reach, or a full collection scans it all (170 ms measured) and stalls every loop.
        gc.collect()
        gc.freeze()
        remove_gc_monitor = install_gc_monitor()
        replays = ReplayRegistry(
            engine,
            scenario,
            _replay_view_maker(settings, view_factory),
            clock_factory,
            ports=tuple(settings.viser_port_base + o for o in REPLAY_PORT_OFFSETS),
        )
        app.state.tgld = AppState(settings, engine, sessions, writer, manager, scenario, study, replays)
        logger.info("TGLD Lab up: %s, scenario %s at %g Hz", settings.base_url, scenario.name, scenario.rates.sim_hz)
        reaper_stop = threading.Event()
        reaper = threading.Thread(
            target=_retire_idle_sessions, args=(manager, settings, reaper_stop), name="tgld-reaper", daemon=True
        )
        if autostart_runtimes:  # with manual stepping the test retires sessions itself
            reaper.start()
        try:
            yield
        finally:
            reaper_stop.set()
            if reaper.is_alive():
                reaper.join()
            replays.close_all()
            manager.stop_all()
            writer.stop()
            rows = writer.stats.rows_written
            if pool is not None:
                pool.close()
                rows += pool.rows_written
            engine.dispose()
            remove_gc_monitor()
            logger.info("TGLD Lab stopped; %d rows written", rows)

    app = FastAPI(
        title="TGLD Lab",
        description="Human-in-the-loop experiment server for the trust-aware game-theoretic lane-changing controller.",
        version="0.1.0",
        lifespan=lifespan,
    )
    app.include_router(health.router)
    app.include_router(admin.router)
    app.include_router(studies.router)
    app.include_router(analysis.router)
    app.include_router(participant.router)
    app.include_router(auth_routes.router)
    app.include_router(auth_routes.tokens)
    app.include_router(replay_routes.router)
    app.include_router(view_proxy.router)
    app.add_middleware(SecurityHeadersMiddleware)

    @app.exception_handler(UnknownSessionError)
    async def _unknown_session(_req: Request, err: UnknownSessionError) -> JSONResponse:
        return JSONResponse(status_code=404, content={"detail": str(err)})

    @app.exception_handler(SessionStateError)
    async def _state_error(_req: Request, err: SessionStateError) -> JSONResponse:
        return JSONResponse(status_code=409, content={"detail": str(err)})

    @app.exception_handler(TgldError)
    async def _domain_error(_req: Request, err: TgldError) -> JSONResponse:
        return JSONResponse(status_code=422, content={"detail": str(err)})

    _mount_static(app)
    return app


def _mount_static(app: FastAPI) -> None:
    try:
        from web_ui.viser_client import STATIC_DIR, VISER_CLIENT_MOUNT, viser_client_dir
    except ImportError as err:
        logger.warning("web_ui is not importable (%s); no static files are served", err)
        return
    app.mount("/static", StaticFiles(directory=STATIC_DIR, check_dir=False), name="static")
    try:
        app.mount(VISER_CLIENT_MOUNT, StaticFiles(directory=viser_client_dir(), html=True), name="viser-client")
    except FileNotFoundError as err:
        logger.warning("no viser client to serve: %s", err)

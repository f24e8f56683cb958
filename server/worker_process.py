"""The session worker's side of the pipe: its main loop (``worker_main``), which builds the session's
surroundings, serves one ``SessionRuntime`` and flushes its rows when told to stop or when the web process
is gone.

The pipe's messages, the clocks and the shutdown are described in ``server.workers`` (the web process's
end: ``ProcessRuntime`` and ``WorkerPool``, which starts ``worker_main`` in each worker process).
"""

from __future__ import annotations

import gc
import logging
import os
import signal
import sys
import threading
from collections.abc import Callable
from dataclasses import replace
from functools import partial
from multiprocessing.connection import Connection
from multiprocessing.reduction import ForkingPickler
from typing import Any

from server.clock import RealClock
from server.errors import RuntimeStoppedError
from server.logs import LogConfig, configure_logging
from server.runtime.session import SessionRuntime
from server.settings import Settings

logger = logging.getLogger("server.workers")
"""The workers' logger of before the split (log filters and readers name it)."""

STOP_TIMEOUT_S = 30.0
"""Longest wait for a worker to flush and exit [s]."""
HEALTH_PUSH_S = 1.0
"""How often a worker sends its writer's health to the web process [s]."""
PARENT_CHECK_S = 1.0
"""How often a worker with nothing to read looks whether its parent is still the web process [s]."""
SHUTDOWN_REASON = "server shutdown"
PARENT_GONE_REASON = "web process gone"


def runtime_calls(rt: SessionRuntime) -> dict[str, Callable[..., object]]:
    """The runtime methods the web process may call in a worker, by the name it sends."""
    return {
        "start": rt.start,
        "connect": rt.connect,
        "page_ready": rt.page_ready,
        "request_next": rt.request_next,
        "advance_to": rt.advance_to,
        "steer": rt.steer,
        "disconnect": rt.disconnect,
    }


class WorkerError(RuntimeStoppedError):
    """A session worker could not start, or died (or was stopped)."""


def worker_main(conn: Connection, settings: Settings, log_config: LogConfig) -> None:
    """A worker process: build the session surroundings, then serve one session until told to stop."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the web process stops us in order
    # SIGTERM comes from multiprocessing when the web process exits without stopping us (a crash):
    # leave the loop below through its finally, so the session is stopped and its rows flushed.
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    configure_logging(replace(log_config, process="worker"))
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    sys.setswitchinterval(settings.gil_switch_interval_s)
    parent_pid = os.getppid()
    try:
        from server.db import make_engine
        from server.persistence import BatchWriter
        from server.runtime.gc_monitor import install_gc_monitor
        from server.startup import make_view_factory, runtime_env

        env = runtime_env(settings)
        env.warm_up()
        engine = make_engine(settings.database_url)
        writer = BatchWriter(engine, flush_interval_s=settings.flush_interval_s)
        writer.start()
    except BaseException as err:  # noqa: BLE001 - reported to the web process, which refuses the session
        conn.send(("failed", f"{type(err).__name__}: {err}"))
        conn.close()
        return
    gc.collect()
    gc.freeze()  # as in the web process: long-lived objects out of the collector's scans
    install_gc_monitor()
    pipe = _WorkerPipe(conn)
    send = pipe.send
    send(("ready", os.getpid()))
    done = threading.Event()
    pusher = threading.Thread(target=_push_health, args=(send, writer, done), name="tgld-worker-health", daemon=True)
    pusher.start()
    rt: SessionRuntime | None = None
    calls: dict[str, Callable[..., object]] = {}

    def handle(name: str, args: tuple, kwargs: dict[str, Any]) -> Any:
        """One call from the web process: build the runtime (``init``), flush the writer, or a runtime method."""
        nonlocal rt, calls
        if name == "init":
            spec, view_port = args
            views = make_view_factory(view_port, settings.mirror_hz) if settings.enable_view else None
            rt = SessionRuntime(
                **spec,
                scenario=env.scenario,
                writer=writer,
                clock=RealClock(),
                params=env.params,
                view_factory=views,
                trust_factory=env.trust_factory,
                style_refiner=env.style_refiner,
                gamma_policy=settings.gamma_source,
                interrupt_after_s=settings.interrupt_after_s,
                on_publish=lambda snap: send(("pub", snap)),
            )
            calls = runtime_calls(rt)
            return None
        if name == "flush":
            rows = writer.flush()
            send(("health", writer.health()))  # before the reply: the caller's next health read sees this flush
            return rows
        if name not in calls:
            raise ValueError(f"no session runtime method {name!r} here")
        return calls[name](*args, **kwargs)

    reason = SHUTDOWN_REASON
    try:
        while True:
            try:
                if not conn.poll(PARENT_CHECK_S):
                    if os.getppid() != parent_pid:  # reparented: the web process died without closing the pipe
                        raise EOFError
                    continue
                msg = conn.recv()
            except (EOFError, OSError):
                logger.warning("the web process is gone; stopping the session")
                reason = PARENT_GONE_REASON
                pipe.broken = True
                break
            kind = msg[0]
            if kind == "input":
                if rt is not None:
                    rt.queue_input(msg[1])
            elif kind in ("call", "cast"):
                cid, name, args, kwargs = msg[1:5] if kind == "call" else (None, msg[1], msg[2], {})
                try:
                    value = handle(name, args, kwargs)
                except Exception as err:  # noqa: BLE001 - becomes the caller's exception
                    if cid is None:
                        logger.exception("session worker: %s failed", name)
                    else:
                        _reply(send, cid, False, err)
                else:
                    if cid is not None:
                        _reply(send, cid, True, value)
            elif kind == "stop":
                if len(msg) > 1:
                    reason = msg[1]
                break
    finally:
        # Each step on its own: one that fails must not skip the flush or the engine's disposal.
        done.set()
        if rt is not None:
            _guarded("stopping the session", partial(rt.stop, reason))
        _guarded("stopping the writer", writer.stop)
        _guarded("closing the database engine", engine.dispose)
        pusher.join(STOP_TIMEOUT_S)
        rows = writer.stats.rows_written
        left = writer.pending_rows
        logger.info("worker stopped (%s): %d rows written, %d left unwritten", reason, rows, left)
        send(("stopped", rows))
        try:
            conn.close()
        except OSError:
            pass


class _WorkerPipe:
    """The worker's end of the pipe for sending: one lock, and every message dropped once the web process is gone.

    The session's last publishes (its trial interrupted at a stop) go through here after the pipe may
    have broken; raising then would leave ``worker_main``'s ``finally`` before the writer is stopped.
    """

    def __init__(self, conn: Connection) -> None:
        self._conn = conn
        self._lock = threading.Lock()
        self.broken = False

    def send(self, msg: tuple) -> None:
        buf = ForkingPickler.dumps(msg)  # outside the guard: an object that does not pickle is the caller's error
        with self._lock:
            if self.broken:
                return
            try:
                self._conn.send_bytes(buf)
            except (OSError, ValueError, EOFError):
                self.broken = True  # the web process is gone; the main loop sees the EOF and stops


def _push_health(send: Callable[[tuple], None], writer: Any, done: threading.Event) -> None:
    """Send the writer's health every ``HEALTH_PUSH_S`` until the worker stops."""
    while not done.wait(HEALTH_PUSH_S):
        send(("health", writer.health()))


def _guarded(what: str, fn: Callable[[], object]) -> None:
    try:
        fn()
    except Exception:  # noqa: BLE001 - logged; the shutdown goes on to flush and close
        logger.exception("session worker: %s failed", what)


def _exit_on_sigterm(_signum: int, _frame: Any) -> None:
    raise SystemExit(0)


def _reply(send: Any, cid: int, ok: bool, value: Any) -> None:
    try:
        send(("reply", cid, ok, value))
    except Exception as err:  # noqa: BLE001 - an exception that does not pickle still reaches the caller
        send(("reply", cid, False, WorkerError(f"{type(value).__name__}: {value} ({err})")))

"""Session runtimes in worker processes: no tick ever holds the GIL the websockets need.

Over 400 lines on purpose: it is one concern, the web process's end of the workers' pipes
(``ProcessRuntime`` and the ``WorkerPool`` that starts and hands out the workers), and a third of
it is this description of the pipe's contract; the worker's end is ``server.worker_process``.

Why: with every session loop a thread of the web process, a websocket
message waited for the GIL behind 8 session threads and the batched writer;
``tgld bench server`` measured a client-to-receipt p99 of 31 to 64 ms at 8
sessions, against a key-to-state budget of one tick plus 10 ms. With
``session_workers="process"`` (the default of ``tgld serve``) each active
session runs its ``SessionRuntime``, its own ``BatchWriter`` and its viser view
in a process of its own. The web process only parses messages, stamps their
receipt and forwards them over a pipe. Each worker has its own GIL, and the
OS schedules the processes preemptively.

One duplex pipe per worker carries pickled tuples:

- web -> worker: ``("call", id, method, args)`` (a reply follows),
  ``("cast", method, args)`` (no reply), ``("input", InputMsg)`` (stamped
  at receipt in the web process) and ``("stop", reason)``.
- worker -> web: ``("ready", pid)`` once the imports and the warm-up are done
  (or ``("failed", message)``), ``("pub", snapshot)`` after every publish of
  the runtime, ``("health", WriterHealth)`` every ``HEALTH_PUSH_S`` (what
  ``/healthz`` aggregates), ``("reply", id, ok, value)`` and
  ``("stopped", rows_written)``.

Ordering: one pipe, read in order on both ends. An answer's ``advance_to``
therefore reaches the runtime before the ``connect`` of the page that follows.
A call's reply comes after the snapshot it published.

Clocks: ``RealClock`` is ``time.perf_counter``, which is CLOCK_MONOTONIC on
Linux, one clock for every process on the host. A receipt stamp made in the
web process is therefore comparable with the worker's tick times (the
dead-man timer, key-to-state).

Signals and shutdown: workers ignore SIGINT, because Ctrl-C reaches the whole
process group. The web process stops them at shutdown, side by side, and each
one flushes its rows first. A worker whose pipe closes (the web process
died), or whose parent changes (``os.getppid``, looked at every
``PARENT_CHECK_S``), stops its session and flushes, as it would at a
shutdown. Every send of a worker goes through one guard that drops the
message once the pipe is broken, so the publishes of the session's last
steps cannot raise ``BrokenPipeError`` out of ``finally`` and skip
``writer.stop()`` and ``engine.dispose()``; each of those steps is guarded on
its own too.

Death of a worker: the web process's reader sees the pipe's EOF and calls the
``on_dead`` of its runtime at once (``RuntimeManager`` marks the trial
interrupted and moves the session on), so nothing waits for the page to come
back to notice.

Spares: the pool keeps ``spares`` workers started and warmed up, so a new
session does not wait for a start (3 to 5 s of imports on this machine). A
worker costs about 330 MB of memory with torch loaded (``tgld bench server``
measures it). One stays with its
session until the server stops.

The worker's end of the pipe (its main loop) is ``server.worker_process``; this module is the web
process's end (``ProcessRuntime``, ``WorkerPool``). The message kinds above are their contract.
"""

from __future__ import annotations

import itertools
import logging
import multiprocessing
import queue
import select
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from functools import partial
from multiprocessing.connection import Connection
from typing import Any

from server.errors import SettingsError
from server.logs import current_log_config, session_logger
from server.persistence import WriterHealth
from server.runtime.input_path import InputMsg
from server.runtime.interface import SessionSpec
from server.settings import Settings
from server.worker_process import SHUTDOWN_REASON, STOP_TIMEOUT_S, WorkerError, worker_main
from tgld.scenario import Scenario

logger = logging.getLogger(__name__)

START_TIMEOUT_S = 180.0
"""Longest wait for a worker's imports and warm-up (a loaded 2-core machine) [s]."""
CALL_TIMEOUT_S = 60.0
"""Longest wait for a call's reply (``connect`` builds the viser view) [s]."""
HEALTH_STALE_S = 10.0
"""A worker whose last health report is older than this counts as unresponsive on ``/healthz`` [s]
(ten missed pushes: a busy machine delays one, never ten)."""


FORKSERVER_PRELOAD = (
    "server.workers",
    "server.worker_process",
    "server.startup",
    "server.db",
    "server.persistence",
    "server.runtime.gc_monitor",
    "server.runtime.warm_up",
    "tgld.controllers.tgld",
    "tgld.controllers.gap_acceptance",
    "tgld.trust.predictor",
    "tgld.style",
    "web_ui.view",
    "server.worker_preload",
)
"""Modules the workers' forkserver imports before it forks any worker (torch with the trust predictor, scipy
with the style classifier, viser with the view); ``server.worker_preload`` last, which freezes them for the
collector. A module that cannot import (web_ui absent) is skipped by multiprocessing; the worker then
imports what it needs itself."""


@dataclass(frozen=True, slots=True)
class WorkerHealth:
    """One session worker as ``/healthz`` sees it: its process and the last writer health it reported."""

    session_id: int
    pid: int | None
    alive: bool
    """The process runs and its pipe is open."""
    writer: WriterHealth | None
    """The worker's ``BatchWriter.health()``, as last pushed; None before the first push."""
    health_age_s: float | None
    """Age of that report [s]; None before the first."""

    @property
    def responsive(self) -> bool:
        """A report came within ``HEALTH_STALE_S`` (or the worker is too new to have sent one)."""
        return self.health_age_s is None or self.health_age_s <= HEALTH_STALE_S


def _writable(conn: Connection) -> bool:
    """True when the pipe can take more bytes now (it is not full: the worker is reading)."""
    _r, w, _x = select.select([], [conn.fileno()], [], 0.0)
    return bool(w)


class _Worker:
    """A started worker process and our end of its pipe."""

    def __init__(self, proc: multiprocessing.process.BaseProcess, conn: Connection) -> None:
        self.proc = proc
        self.conn = conn
        self.ready = False
        """Its ``ready`` message has been read."""
        self._proc_lock = threading.Lock()
        """One thread at a time asks after the process: a forkserver child's exit status is read from a pipe,
        and two threads reading it at once would get it and 255."""

    def join(self, timeout_s: float) -> None:
        with self._proc_lock:
            self.proc.join(timeout_s)

    def is_alive(self) -> bool:
        with self._proc_lock:
            return self.proc.is_alive()

    @property
    def exitcode(self) -> int | None:
        with self._proc_lock:
            return self.proc.exitcode

    def wait_ready(self, timeout_s: float) -> None:
        """Block until the worker has imported and warmed up; ``WorkerError`` when it failed or took too long."""
        if self.ready:
            return
        if not self.conn.poll(timeout_s):
            self.kill()
            raise WorkerError(f"a session worker did not start within {timeout_s:g} s")
        try:
            msg = self.conn.recv()
        except (EOFError, OSError):
            self.join(1.0)
            raise WorkerError(f"a session worker exited while starting (exit code {self.exitcode})") from None
        if msg[0] != "ready":
            self.join(STOP_TIMEOUT_S)
            raise WorkerError(f"a session worker could not start: {msg[1]}")
        self.ready = True

    def kill(self) -> None:
        """End the process now (it did not answer)."""
        if self.is_alive():
            self.proc.kill()
        self.join(STOP_TIMEOUT_S)


class ProcessRuntime:
    """The web process's handle on a session runtime that runs in a worker process.

    It has the same surface as ``SessionRuntime`` for the routes and the manager. Reads come from
    the last snapshot the worker published. ``submit_input`` and ``disconnect`` return at once, and
    the other methods wait for the worker's reply.
    """

    def __init__(
        self,
        worker: _Worker,
        read_spec: Callable[[], SessionSpec],
        scenario: Scenario,
        view_port: int,
        start_timeout_s: float = START_TIMEOUT_S,
        on_stopped: Callable[[], None] | None = None,
        on_dead: Callable[[ProcessRuntime], None] | None = None,
    ) -> None:
        self.scenario = scenario
        self.view_port = view_port
        """The port the worker's viser view tries first (viser moves on to the next free one)."""
        self._on_stopped = on_stopped
        self._on_dead = on_dead
        """Called once, on the reader thread, when the worker exits without being stopped (it crashed)."""
        self._worker = worker
        self._health: WriterHealth | None = None
        self._health_at_s: float | None = None
        self._outbox: queue.SimpleQueue[tuple | None] = queue.SimpleQueue()
        """Messages the sender thread writes, in order, when the pipe cannot take them at once."""
        self._write_lock = threading.Lock()
        self._state_lock = threading.Lock()
        self._in_flight = 0
        """Messages in the outbox or being written by the sender thread."""
        self._pending: dict[int, list[Any]] = {}
        self._ids = itertools.count(1)
        self._published: dict[str, Any] = {}
        self._stopped = threading.Event()
        self._stopping = False
        self._dead: str | None = None
        """Set when the pipe reached EOF, for whatever reason."""
        self._crashed: str | None = None
        """Set when that EOF came without a stop asked for first: the worker crashed (it stays set after a stop)."""
        self.rows_written = 0
        worker.wait_ready(start_timeout_s)
        # Read the session's row only now that the worker is up: answers given while it started count.
        spec = read_spec()
        self.session_id: int = spec["session_id"]
        self.token: str = spec["token"]
        self.pid = worker.proc.pid
        self._reader = threading.Thread(target=self._read, name=f"tgld-worker-{self.session_id}", daemon=True)
        self._reader.start()
        self._sender = threading.Thread(target=self._send_loop, name=f"tgld-worker-send-{self.session_id}", daemon=True)
        self._sender.start()
        try:
            self._call("init", spec, view_port)
        except BaseException:
            self.stop()
            raise

    # The runtime's surface ---------------------------------------------------------------------

    @property
    def dead(self) -> str | None:
        """Why the worker is gone when it exited without being stopped (it crashed); None while it runs."""
        return self._crashed

    @property
    def phase(self) -> str:
        return self._published["phase"]

    @property
    def step_index(self) -> int:
        return self._published["step_index"]

    @property
    def version(self) -> int:
        return self._published["version"]

    @property
    def connections(self) -> int:
        return self._published["connections"]

    def snapshot(self) -> dict[str, Any]:
        """The worker's last published snapshot."""
        return dict(self._published)

    def worker_health(self) -> WorkerHealth:
        """The process's liveness and the writer health it last pushed (never waits for the worker)."""
        at = self._health_at_s
        return WorkerHealth(
            session_id=self.session_id,
            pid=self.pid,
            alive=self._dead is None,  # the pipe is open: only the process's exit closes its end
            writer=self._health,
            health_age_s=None if at is None else time.monotonic() - at,
        )

    def submit_input(self, msg: InputMsg) -> None:
        """Stamp the receipt here, where it happens, and forward the message."""
        self._send(("input", replace(msg, recv_clock_s=time.perf_counter(), recv_unix_ms=time.time() * 1e3)))

    def start(self) -> None:
        self._call("start")

    def connect(self) -> None:
        self._call("connect")

    def page_ready(self) -> None:
        self._call("page_ready")

    def request_next(self) -> bool:
        return bool(self._call("request_next"))

    def advance_to(self, index: int, *, gamma: float, gamma_source: str) -> None:
        self._call("advance_to", index, gamma=gamma, gamma_source=gamma_source)

    def steer(self, action: str, notice: str | None = None) -> str:
        return str(self._call("steer", action, notice))

    def flush(self) -> int:
        """Write the worker's buffered rows now (an export wants everything up to this moment); rows written."""
        return int(self._call("flush"))

    def disconnect(self) -> None:
        """Tell the worker without waiting (the route calls this from a finishing websocket handler)."""
        try:
            self._send(("cast", "disconnect", ()))
        except WorkerError:
            pass  # the worker is gone; nothing is connected to it any more

    def request_stop(self, reason: str = SHUTDOWN_REASON) -> None:
        """Ask the worker to stop its session and flush; ``stop`` waits for it."""
        self._stopping = True
        try:
            self._send(("stop", reason))
        except WorkerError:
            pass

    def stop(self, reason: str = SHUTDOWN_REASON) -> None:
        """Stop the session (a running trial is marked interrupted with ``reason``), flush its rows, end the process."""
        if not self._stopping:
            self.request_stop(reason)
        if not self._stopped.wait(STOP_TIMEOUT_S):
            session_logger(logger, self.session_id).error(
                "worker %s did not stop within %g s; killing it", self._worker.proc.pid, STOP_TIMEOUT_S
            )
        self._worker.join(STOP_TIMEOUT_S)
        if self._worker.is_alive():
            self._worker.kill()
        # The reader ends on the pipe's EOF once the process is gone; close our end only after it.
        self._reader.join(STOP_TIMEOUT_S)
        self._outbox.put(None)
        self._sender.join(STOP_TIMEOUT_S)
        self._worker.conn.close()
        if self._on_stopped is not None:
            self._on_stopped()
            self._on_stopped = None

    # The pipe ----------------------------------------------------------------------------------

    def _send(self, msg: tuple) -> None:
        """Send ``msg`` to the worker without ever blocking the caller; ``WorkerError`` once it is gone.

        The caller writes it itself when nothing is queued and the pipe has room (no thread hop on the
        input path). Otherwise the sender thread writes it, after the queued ones, so a stuck worker
        blocks that thread and never the event loop.
        """
        if self._dead is not None:
            raise WorkerError(self._dead)
        with self._state_lock:
            if self._in_flight or not self._write_lock.acquire(blocking=False):
                self._enqueue(msg)
                return
        try:
            if _writable(self._worker.conn):
                self._worker.conn.send(msg)
            else:
                with self._state_lock:
                    self._enqueue(msg)
        except (OSError, ValueError):
            raise WorkerError(f"session {self.session_id}: its worker is gone") from None
        finally:
            self._write_lock.release()

    def _enqueue(self, msg: tuple) -> None:
        self._in_flight += 1  # under _state_lock
        self._outbox.put(msg)

    def _send_loop(self) -> None:
        while (msg := self._outbox.get()) is not None:
            try:
                with self._write_lock:
                    self._worker.conn.send(msg)
            except (OSError, ValueError):
                return  # the worker is gone: the reader sees the pipe's EOF and fails what waits
            finally:
                with self._state_lock:
                    self._in_flight -= 1

    def _call(self, name: str, *args: Any, **kwargs: Any) -> Any:
        cid = next(self._ids)
        slot: list[Any] = [threading.Event(), False, None]
        self._pending[cid] = slot
        try:
            self._send(("call", cid, name, args, kwargs))
            if not slot[0].wait(CALL_TIMEOUT_S):
                raise WorkerError(f"session {self.session_id}: no reply to {name} within {CALL_TIMEOUT_S:g} s")
        finally:
            self._pending.pop(cid, None)
        _, ok, value = slot
        if not ok:
            raise value
        return value

    def _read(self) -> None:
        conn = self._worker.conn
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                break
            kind = msg[0]
            if kind == "pub":
                self._published = msg[1]
            elif kind == "health":
                self._health, self._health_at_s = msg[1], time.monotonic()
            elif kind == "reply":
                slot = self._pending.get(msg[1])
                if slot is not None:
                    slot[1], slot[2] = msg[2], msg[3]
                    slot[0].set()
            elif kind == "stopped":
                self.rows_written = msg[1]
                self._stopped.set()
        self._worker.join(1.0)  # the exit code, when the EOF came from the process's end
        self._dead = f"session {self.session_id}: its worker process exited (code {self._worker.exitcode})"
        crashed = not self._stopping
        if crashed:
            self._crashed = self._dead
        self._stopped.set()
        for slot in list(self._pending.values()):
            slot[1], slot[2] = False, WorkerError(self._dead)
            slot[0].set()
        if crashed and self._on_dead is not None:
            try:
                self._on_dead(self)
            except Exception:  # noqa: BLE001 - the next load recovers the session instead
                session_logger(logger, self.session_id).exception("handling the death of its worker failed")


class WorkerPool:
    """Starts session workers, keeping ``spares`` of them started ahead of need."""

    def __init__(self, settings: Settings, *, spares: int = 1, scenario: Scenario | None = None) -> None:
        from server.startup import load_settings_scenario

        self.settings = settings
        self.scenario = scenario or load_settings_scenario(settings)
        self.spares = spares
        # Never fork this process (it runs threads): fork a forkserver instead, a single-threaded process that
        # has imported what every worker needs (FORKSERVER_PRELOAD), so the workers share those pages.
        self._ctx = multiprocessing.get_context("forkserver")
        self._ctx.set_forkserver_preload(list(FORKSERVER_PRELOAD))
        self._spare: list[_Worker] = []
        self._lock = threading.Lock()
        self._ports_in_use: set[int] = set()
        self._closed = False
        self._runtimes: list[ProcessRuntime] = []
        self.spawned = 0
        """Worker processes started so far (spares included)."""

    def start(self, *, wait: bool = False) -> None:
        """Start the spares (they warm up in the background).

        With ``wait`` block until they are ready: a worker that cannot start (the trust model's weights
        missing, the database unreachable) raises ``SettingsError`` with its reason, as the web process's
        own start-up would have when it loaded the models itself.
        """
        with self._lock:
            while len(self._spare) < self.spares:
                self._spare.append(self._spawn())
            spares = list(self._spare)
        if not wait:
            return
        for w in spares:
            try:
                w.wait_ready(START_TIMEOUT_S)
            except WorkerError as err:
                self.close()
                raise SettingsError(f"the session workers cannot start: {err}") from None

    def _spawn(self) -> _Worker:
        ours, theirs = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(
            target=worker_main,
            args=(theirs, self.settings, current_log_config()),
            name="tgld-session-worker",
            daemon=True,
        )
        proc.start()
        theirs.close()
        self.spawned += 1
        return _Worker(proc, ours)

    def spare_pids(self) -> list[int | None]:
        """The process ids of the spares started and not yet handed to a session."""
        with self._lock:
            return [w.proc.pid for w in self._spare]

    def runtime(
        self, read_spec: Callable[[], SessionSpec], on_dead: Callable[[ProcessRuntime], None] | None = None
    ) -> ProcessRuntime:
        """A worker for the session ``read_spec`` reads (a spare when one is there), and a new spare started.

        ``on_dead`` is called when that worker dies without being stopped (``ProcessRuntime``).
        """
        with self._lock:
            if self._closed:
                raise WorkerError("the server is shutting down")
            for dead in [w for w in self._spare if not w.is_alive()]:  # died while waiting (OOM killer, ...)
                logger.error("a spare worker exited (code %s); starting another", dead.exitcode)
                self._spare.remove(dead)
                dead.conn.close()
            worker = self._spare.pop(0) if self._spare else self._spawn()
            while len(self._spare) < self.spares:
                self._spare.append(self._spawn())
            # The lowest view port no active session holds: a retired session's port is used again, so
            # the ports stay in a small range (docker-compose maps TGLD_VISER_PORT_BASE and the next 15).
            port = next(p for p in itertools.count(self.settings.viser_port_base) if p not in self._ports_in_use)
            self._ports_in_use.add(port)
        try:
            rt = ProcessRuntime(
                worker,
                read_spec,
                self.scenario,
                view_port=port,
                on_stopped=partial(self._release_port, port),
                on_dead=on_dead,
            )
        except BaseException:
            worker.kill()
            self._release_port(port)
            raise
        with self._lock:
            self._runtimes.append(rt)
        session_logger(logger, rt.session_id).info("runs in worker process %d", rt.pid)
        return rt

    def _release_port(self, port: int) -> None:
        with self._lock:
            self._ports_in_use.discard(port)

    @property
    def rows_written(self) -> int:
        """Rows the stopped workers wrote."""
        return sum(rt.rows_written for rt in self._runtimes)

    def close(self) -> None:
        """Stop the spares (the manager stops the session workers)."""
        with self._lock:
            self._closed = True
            spares, self._spare = self._spare, []
        for w in spares:
            try:
                w.conn.send(("stop",))
            except (OSError, ValueError):
                pass
        for w in spares:
            w.join(STOP_TIMEOUT_S)
            if w.is_alive():
                w.kill()
            w.conn.close()

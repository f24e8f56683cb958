"""The render pump: a session's view is drawn from a thread of its own, off the tick and outside the session lock."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any, Protocol

from tgld.scenario import Scenario
from tgld.sim import World


class View(Protocol):
    """The driving view of one session (``web_ui.view.SessionView``)."""

    port: int

    def client_count(self) -> int:
        """Browsers connected to the view, whatever their role."""

    def main_client_count(self) -> int:
        """Clients of the participant's own main view: the only ones that start or resume a drive."""

    def update(self, world: World, hud: dict[str, Any]) -> None:
        """Show ``world`` and the HUD values."""

    def close(self) -> None:
        """Release the view's server."""


ViewFactory = Callable[[Scenario], View]
"""Makes a session's view for a scenario."""


class RenderPump:
    """Pushes the latest world to a view from its own thread.

    The loop only drops (world, hud) into a one-slot mailbox; a frame that is
    not drawn before the next one arrives is skipped (only the newest matters).
    """

    def __init__(self, view: View, name: str) -> None:
        self.view = view
        self._slot: tuple[World, dict[str, Any]] | None = None
        self._lock = threading.Lock()
        self._ready = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def post(self, world: World, hud: dict[str, Any]) -> None:
        """Offer a frame."""
        with self._lock:
            self._slot = (world, hud)
        self._ready.set()

    def _run(self) -> None:
        while True:
            self._ready.wait()
            self._ready.clear()
            with self._lock:
                frame, self._slot = self._slot, None
            if frame is not None:
                self.view.update(*frame)
            if self._stop.is_set():
                return  # after drawing the last frame offered

    def close(self) -> None:
        """Draw the pending frame, stop the thread, then close the view."""
        self._stop.set()
        self._ready.set()
        self._thread.join()
        self.view.close()

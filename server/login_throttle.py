"""Failed-login throttling of the admin login (``server.auth``): per address and per user name, in a
sliding window, in memory and bounded (docs/protocol_server.md, "Admin login").
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class ThrottleParams:
    """Failed-login limits over a sliding window."""

    max_failures_per_client: int = 5
    """Failures from one address within ``window_s`` before its next attempt is refused."""
    max_failures_per_user: int = 10
    """Failures for one user name (known or not) within ``window_s`` before its next attempt is refused.
    Higher than per client so one address cannot lock the admin out alone as fast."""
    window_s: float = 900.0
    max_keys: int = 10_000
    """Addresses and names remembered at most (the oldest are forgotten): bounded memory under a flood."""


class LoginThrottle:
    """Failed logins per key (``client:ADDR``, ``user:NAME``) in a sliding window; thread-safe."""

    def __init__(self, params: ThrottleParams, now_s: Callable[[], float] = time.monotonic) -> None:
        self.params = params
        self._now_s = now_s
        self._lock = threading.Lock()
        self._failures: dict[str, deque[float]] = {}

    def _recent(self, key: str, now: float) -> deque[float]:
        q = self._failures.get(key)
        if q is None:
            return deque()
        while q and q[0] <= now - self.params.window_s:
            q.popleft()
        if not q:
            del self._failures[key]
        return q

    def retry_after_s(self, client: str, username: str) -> float:
        """Seconds until an attempt by ``client`` for ``username`` is allowed again; 0 when it is now."""
        p = self.params
        now = self._now_s()
        wait = 0.0
        with self._lock:
            for key, limit in (
                (f"client:{client}", p.max_failures_per_client),
                (f"user:{username}", p.max_failures_per_user),
            ):
                q = self._recent(key, now)
                if len(q) >= limit:
                    # The attempt is allowed once the failure that made the count reach the limit leaves the window.
                    wait = max(wait, q[-limit] + p.window_s - now)
        return wait

    def record_failure(self, client: str, username: str) -> None:
        now = self._now_s()
        with self._lock:
            for key in (f"client:{client}", f"user:{username}"):
                self._failures.setdefault(key, deque()).append(now)
            while len(self._failures) > self.params.max_keys:
                del self._failures[next(iter(self._failures))]

    def record_success(self, client: str, username: str) -> None:
        with self._lock:
            self._failures.pop(f"client:{client}", None)
            self._failures.pop(f"user:{username}", None)

"""Benchmarks (``tgld bench NAME``; ``tgld bench`` alone runs them all into one report, ``report.py``).

Each benchmark module has ``HELP``, ``register(parser)`` and ``run(args)``, and a ``measure(...)``
that returns a typed result with ``figures()``: the ``Figure`` records the report shows, each
beside its target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Figure:
    """One measured figure of a benchmark, beside its target when it has one."""

    name: str
    value: float
    unit: str
    target: str = ""
    """The target as written (``<= 2 ms``, ``>= 10x``); empty when the figure has none."""
    met: bool | None = None
    """Whether ``value`` meets ``target``; None when there is no target (or nothing was measured)."""
    note: str = ""

    def value_text(self) -> str:
        """The value with a precision that suits its size."""
        v = self.value
        if math.isnan(v):
            return "n/a"
        if abs(v) >= 1000:
            return f"{v:,.0f}"
        if abs(v) >= 100:
            return f"{v:.0f}"
        if abs(v) >= 10:
            return f"{v:.1f}"
        return f"{v:.3f}"


def at_most(name: str, value: float, unit: str, target: float, note: str = "") -> Figure:
    """A figure whose target is an upper bound."""
    met = None if math.isnan(value) else value <= target
    return Figure(name, value, unit, f"<= {target:.4g} {unit}".rstrip(), met, note)


def at_least(name: str, value: float, unit: str, target: float, note: str = "") -> Figure:
    """A figure whose target is a lower bound."""
    met = None if math.isnan(value) else value >= target
    return Figure(name, value, unit, f">= {target:.4g} {unit}".rstrip(), met, note)

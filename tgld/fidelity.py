"""Paper fidelity: the headless study's group statistics next to the numbers the paper reports.

The paper's numbers live in one data file (``data/paper/paper_values.toml``),
each with its place in the paper. ``fidelity_rows`` is pure: trial rows in
(as ``tgld simulate`` writes them to trials.csv, or as read back from it),
one ``FidelityRow`` per paper value out, with our median [IQR], the
statistic compared and whether it lies within tolerance (default +-20 %).
The safety cells compare ``min_thw_s`` and ``min_distance_m``, the minima during
the SV's lane change, which is where Sec. III-C measures them ("during lane
changes"; ``tgld.metrics``).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from tgld.errors import ParameterError

PAPER_VALUES_PATH = Path(__file__).resolve().parent.parent / "data" / "paper" / "paper_values.toml"
"""The shipped paper values."""

Statistic = Literal["median", "range", "minimum", "maximum", "share"]

_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)


class _ValueModel(BaseModel):
    model_config = _STRICT
    group: Literal["D-H", "D-L", "A-H", "A-L", "all"]
    metric: str = Field(min_length=1)
    statistic: Statistic
    value: float | None = None
    low: float | None = None
    high: float | None = None
    source: str = Field(min_length=1)

    @model_validator(mode="after")
    def _shape(self) -> _ValueModel:
        if self.statistic == "range":
            if self.low is None or self.high is None or self.value is not None or self.low > self.high:
                raise ValueError("a range needs low <= high and no value")
        elif self.value is None or self.low is not None or self.high is not None:
            raise ValueError(f"a {self.statistic} needs value and no low/high")
        return self


class _FileModel(BaseModel):
    model_config = _STRICT
    tolerance: float = Field(gt=0.0, lt=1.0)
    value: list[_ValueModel] = Field(min_length=1)


@dataclass(frozen=True, slots=True)
class PaperValue:
    """One number the paper reports."""

    group: str
    """D-H, D-L, A-H, A-L, or ``all``."""
    metric: str
    """trials.csv column, ``sv_jerk_below_hv`` or ``trust_high``."""
    statistic: Statistic
    """What the paper's number is (median, range, minimum, maximum, share)."""
    value: float
    """The number (the midpoint for a range)."""
    low: float
    """Lower end of a range (= value otherwise)."""
    high: float
    """Upper end of a range (= value otherwise)."""
    source: str
    """Where in the paper."""


@dataclass(frozen=True, slots=True)
class PaperValues:
    """The paper's numbers and the tolerance of the comparison."""

    tolerance: float
    """Relative tolerance [-], e.g. 0.2 for +-20 %."""
    values: tuple[PaperValue, ...]
    """Every reported number."""


@dataclass(frozen=True, slots=True)
class FidelityRow:
    """One paper value against the headless study."""

    group: str
    """Group."""
    metric: str
    """Metric."""
    statistic: str
    """What is compared."""
    paper: str
    """The paper's value as reported (``2.44``, ``15.51-17.58``)."""
    source: str
    """Where in the paper."""
    n: int
    """Our trials in the group (with a finite value of the metric)."""
    median: float
    """Our median (NaN without trials)."""
    q1: float
    """Our 25th percentile."""
    q3: float
    """Our 75th percentile."""
    ours: float
    """Our statistic compared with the paper's (median, min, max or share)."""
    within: bool
    """Whether ours lies within tolerance of the paper's value."""

    def as_row(self) -> dict[str, object]:
        """A CSV row."""
        return {
            "group": self.group,
            "metric": self.metric,
            "statistic": self.statistic,
            "paper": self.paper,
            "ours": self.ours,
            "median": self.median,
            "q1": self.q1,
            "q3": self.q3,
            "n": self.n,
            "within_tolerance": self.within,
            "source": self.source,
        }


FIDELITY_COLUMNS = (
    "group",
    "metric",
    "statistic",
    "paper",
    "ours",
    "median",
    "q1",
    "q3",
    "n",
    "within_tolerance",
    "source",
)
"""Columns of analysis/paper_fidelity.csv."""


def load_paper_values(path: str | Path | None = None) -> PaperValues:
    """Read and validate the paper values (the shipped file when ``path`` is None)."""
    p = Path(path) if path is not None else PAPER_VALUES_PATH
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
        m = _FileModel.model_validate(data)
    except (OSError, tomllib.TOMLDecodeError) as err:
        raise ParameterError(f"cannot read paper values {p}: {err}") from None
    except ValidationError as err:
        lines = [f"{'.'.join(str(x) for x in e['loc'])}: {e['msg']}" for e in err.errors()]
        raise ParameterError(f"invalid paper values {p}:\n  " + "\n  ".join(lines)) from None
    vals = []
    for v in m.value:
        if v.statistic == "range":
            assert v.low is not None and v.high is not None
            lo, hi, mid = v.low, v.high, 0.5 * (v.low + v.high)
        else:
            assert v.value is not None
            lo = hi = mid = v.value
        vals.append(PaperValue(v.group, v.metric, v.statistic, mid, lo, hi, v.source))
    return PaperValues(m.tolerance, tuple(vals))


def _float(x: object) -> float:
    if x is None or x == "":
        return math.nan
    if isinstance(x, bool):
        return float(x)
    if isinstance(x, int | float):
        return float(x)
    return float(str(x))


def _metric_values(rows: Sequence[Mapping[str, object]], metric: str) -> list[float]:
    out: list[float] = []
    for r in rows:
        if metric == "sv_jerk_below_hv":
            out.append(float(_float(r["max_jerk_sv_mps3"]) < _float(r["max_jerk_hv_mps3"])))
        elif metric == "trust_high":
            out.append(float(str(r["trust_group"]) == "H"))
        else:
            out.append(_float(r[metric]))
    return [v for v in out if math.isfinite(v)]


def _fmt_paper(v: PaperValue) -> str:
    return f"{v.low:g}-{v.high:g}" if v.statistic == "range" else f"{v.value:g}"


def fidelity_rows(
    trials: Sequence[Mapping[str, object]], values: PaperValues | None = None, *, controller: str = "tgld"
) -> list[FidelityRow]:
    """For each paper value: the paper's number, our median [IQR], our statistic, within tolerance.

    ``trials`` are trials.csv rows (strings or numbers); only ``controller``'s trials count (the
    paper's Figs. 4-6 are of TGLD). ``values`` defaults to the shipped paper values.
    """
    pv = values if values is not None else load_paper_values()
    tol = pv.tolerance
    rows = [r for r in trials if str(r["controller"]) == controller]
    out: list[FidelityRow] = []
    for v in pv.values:
        grp = rows if v.group == "all" else [r for r in rows if str(r["group"]) == v.group]
        xs = np.asarray(_metric_values(grp, v.metric), dtype=np.float64)
        if xs.size == 0:
            out.append(FidelityRow(v.group, v.metric, v.statistic, _fmt_paper(v), v.source, 0, *(math.nan,) * 4, False))
            continue
        med, q1, q3 = (float(q) for q in np.percentile(xs, [50.0, 25.0, 75.0]))
        if v.statistic == "median":
            ours = med
            within = abs(ours - v.value) <= tol * abs(v.value)
        elif v.statistic == "range":
            ours = med
            within = v.low * (1.0 - tol) <= ours <= v.high * (1.0 + tol)
        elif v.statistic == "minimum":
            ours = float(xs.min())
            within = abs(ours - v.value) <= tol * abs(v.value)
        elif v.statistic == "maximum":
            ours = float(xs.max())
            within = abs(ours - v.value) <= tol * abs(v.value)
        else:
            ours = float(xs.mean())
            within = abs(ours - v.value) <= tol * abs(v.value)
        out.append(
            FidelityRow(
                v.group, v.metric, v.statistic, _fmt_paper(v), v.source, int(xs.size), med, q1, q3, ours, within
            )
        )
    return out


def format_fidelity_table(rows: Sequence[FidelityRow]) -> str:
    """A Markdown table of ``rows`` (for reports and the CLI)."""
    lines = [
        "| group | metric | statistic | paper | ours | median [IQR] | n | within |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r.group} | {r.metric} | {r.statistic} | {r.paper} | {r.ours:.3g} | "
            f"{r.median:.3g} [{r.q1:.3g}, {r.q3:.3g}] | {r.n} | {'yes' if r.within else 'no'} |"
        )
    return "\n".join(lines)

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
import numpy.typing as npt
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
    limit: str = ""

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
    limit: str = ""
    """What our scenario, drivers or controller cannot represent of this value, and why (docs/drivers.md);
    empty when nothing is known to stand in the way. Shown in ``why`` only when the cell misses."""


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
    why: str = ""
    """For a cell that misses: the documented limit (``PaperValue.limit``) and a measurement of where
    our value comes from (the statistic by the gap the SV took, and for the jerk comparison the two
    jerks); empty when within tolerance (issue 11: "where the scenario cannot represent one, the
    table says why, with a measurement")."""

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
            "why": self.why,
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
    "why",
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
        vals.append(PaperValue(v.group, v.metric, v.statistic, mid, lo, hi, v.source, v.limit))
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


def _statistic(xs: npt.NDArray[np.float64], statistic: Statistic) -> float:
    """Our number for a paper statistic: the median (of a median or a range), the group's
    minimum or maximum, or the share (mean of 0/1 values)."""
    if statistic == "minimum":
        return float(xs.min())
    if statistic == "maximum":
        return float(xs.max())
    if statistic == "share":
        return float(xs.mean())
    return float(np.median(xs))


def _by_gap(grp: Sequence[Mapping[str, object]], v: PaperValue) -> str:
    """The compared statistic per gap the SV took, e.g. "AV2|HV1 1.2 (n=15), AV3|- 14.2 (n=6)".

    The gap decides the geometry of the interaction (ahead of HV1 the HV follows the SV; behind it
    the SV follows), so a statistic that lies between the gaps' values, or is set by one of them,
    shows here. Rows without ``gap_taken`` (a live export) give an empty string."""
    gaps = sorted({str(r["gap_taken"]) for r in grp if r.get("gap_taken") not in (None, "")})
    parts = []
    for gap in gaps:
        xs = np.asarray(_metric_values([r for r in grp if str(r.get("gap_taken")) == gap], v.metric))
        if xs.size:
            parts.append(f"{gap} {_statistic(xs, v.statistic):.3g} (n={xs.size})")
    return ", ".join(parts)


def _jerks(grp: Sequence[Mapping[str, object]]) -> str:
    """Median max jerk of the SV and of the HV [m/s^3], for the jerk comparison."""
    sv = np.asarray(_metric_values(grp, "max_jerk_sv_mps3"))
    hv = np.asarray(_metric_values(grp, "max_jerk_hv_mps3"))
    if not (sv.size and hv.size):
        return ""
    return f"median max jerk SV {np.median(sv):.3g}, HV {np.median(hv):.3g} m/s^3"


def _why(grp: Sequence[Mapping[str, object]], v: PaperValue) -> str:
    """The ``why`` of a cell that misses: the documented limit, then the measurement."""
    measured = _jerks(grp) if v.metric == "sv_jerk_below_hv" else _by_gap(grp, v)
    label = "" if v.metric == "sv_jerk_below_hv" else f"{v.statistic} by gap taken: "
    parts = [v.limit] if v.limit else []
    if measured:
        parts.append(f"Measured: {label}{measured}.")
    return " ".join(parts)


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
            nan = math.nan
            why = "No trial of this group has a finite value of the metric."
            out.append(
                FidelityRow(v.group, v.metric, v.statistic, _fmt_paper(v), v.source, 0, nan, nan, nan, nan, False, why)
            )
            continue
        med, q1, q3 = (float(q) for q in np.percentile(xs, [50.0, 25.0, 75.0]))
        ours = med if v.statistic in ("median", "range") else _statistic(xs, v.statistic)
        if v.statistic == "range":
            within = v.low * (1.0 - tol) <= ours <= v.high * (1.0 + tol)
        else:
            within = abs(ours - v.value) <= tol * abs(v.value)
        out.append(
            FidelityRow(
                v.group,
                v.metric,
                v.statistic,
                _fmt_paper(v),
                v.source,
                int(xs.size),
                med,
                q1,
                q3,
                ours,
                within,
                "" if within else _why(grp, v),
            )
        )
    return out


def format_fidelity_table(rows: Sequence[FidelityRow]) -> str:
    """A Markdown table of ``rows`` (for reports and the CLI)."""
    lines = [
        "| group | metric | statistic | paper | ours | median [IQR] | n | within | why |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r.group} | {r.metric} | {r.statistic} | {r.paper} | {r.ours:.3g} | "
            f"{r.median:.3g} [{r.q1:.3g}, {r.q3:.3g}] | {r.n} | {'yes' if r.within else 'no'} | {r.why} |"
        )
    return "\n".join(lines)

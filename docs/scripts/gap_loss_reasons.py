"""Why TGLD trials lose the gap in front of the HV, at two constant trust levels (docs/controller.md, "Round 8").

Usage: python docs/scripts/gap_loss_reasons.py LOW_DIR HIGH_DIR [LOW_DIR HIGH_DIR ...]

Each pair is two `tgld simulate --controllers tgld --trust constant --trust-value P` folders of
the same study (seed, participants, trials), P low then high. Trials pair by trial_id.

For every TGLD trial that does not end in the HV's gap ("AV2|HV1", the gap whose follower is HV1)
it reads the trial's decisions while the chosen gap was the HV's and classifies why the lane change
into it did not start, from the decision's `override` (the safety layer's reason,
`tgld.controllers.safety.lane_change_check`):

- `lead gap`: the critical lead gap to AV2 (4 m + 0.8 s of the SV's speed, with closing);
- `lead braking`: the lane change would begin with urgent braking behind AV2 (round 7);
- `lag margin`: the HV's critical lag gap under the predicted response (the trust-dependent check);
- `lag rule`: the fixed lag rule (the lag kept at its speed);
- `ramp end`: too close to the ramp end to complete the move;
- `deferred`: the blinker not on long enough, or just aborted.

A trial counts once per class it shows. The lead check runs before the lag check, so a decision
refused for its lead gap says nothing of its lag. It prints the counts per level, and for the pairs
whose gap differs between the levels, the classes of the level at which the HV's gap was lost.
Reads only; writes nothing.
"""

from __future__ import annotations

import csv
import sys
from collections import Counter
from pathlib import Path

HV_GAP = "AV2|HV1"
CLASSES = ("lead gap", "lead braking", "lag margin", "lag rule", "ramp end", "deferred")


def refusal_class(override: str) -> str | None:
    """The class of a lane-change refusal or deferral (module docstring), None for any other override."""
    if override.startswith("lane change deferred"):
        return "deferred"
    if not override.startswith("lane change refused: "):
        return None
    why = override.removeprefix("lane change refused: ")
    if why.startswith("lead gap"):
        return "lead braking" if "IDM" in why else "lead gap"
    if why.startswith("lag gap"):
        return "lag margin" if "predicted margin" in why else "lag rule"
    if why.startswith("too close to the ramp end"):
        return "ramp end"
    return why


def gaps_taken(folder: Path) -> dict[str, str]:
    """trial_id -> gap taken, TGLD trials only."""
    with open(folder / "trials.csv", newline="") as f:
        return {r["trial_id"]: r["gap_taken"] for r in csv.DictReader(f) if r["controller"] == "tgld"}


def loss_classes(folder: Path, trials: set[str]) -> dict[str, set[str]]:
    """trial_id -> refusal classes of its decisions aimed at the HV's gap, for ``trials``."""
    out: dict[str, set[str]] = {t: set() for t in trials}
    seen: set[tuple[str, str]] = set()
    with open(folder / "decisions.csv", newline="") as f:
        for r in csv.DictReader(f):
            key = (r["trial_id"], r["tick"])
            if r["trial_id"] not in out or key in seen:
                continue
            seen.add(key)  # a decision has one row per recorded quantity; its fields repeat
            if r["chosen_gap"] == HV_GAP:
                cls = refusal_class(r["override"] or "")
                if cls is not None:
                    out[r["trial_id"]].add(cls)
    return out


def _counts(classes: dict[str, set[str]]) -> str:
    c = Counter(k for v in classes.values() for k in v)
    none = sum(1 for v in classes.values() if not v)
    parts = [f"{k} {c[k]}" for k in CLASSES if c[k]] + [f"{k} {c[k]}" for k in sorted(set(c) - set(CLASSES))]
    return ", ".join(parts + [f"none {none}"])


def report(low: Path, high: Path) -> None:
    g_lo, g_hi = gaps_taken(low), gaps_taken(high)
    if set(g_lo) != set(g_hi):
        raise SystemExit(f"{low} and {high} hold different TGLD trials: not the same study")
    lost_lo = {t for t, g in g_lo.items() if g != HV_GAP}
    lost_hi = {t for t, g in g_hi.items() if g != HV_GAP}
    c_lo, c_hi = loss_classes(low, lost_lo), loss_classes(high, lost_hi)
    differ = sorted(t for t in g_lo if g_lo[t] != g_hi[t])
    print(f"## {low.name} vs {high.name}: {len(g_lo)} TGLD trials, gap differs in {len(differ)}")
    print(f"- HV's gap lost at low: {len(lost_lo)} trials; classes: {_counts(c_lo)}")
    print(f"- HV's gap lost at high: {len(lost_hi)} trials; classes: {_counts(c_hi)}")
    lost_only_lo = {t: c_lo[t] for t in differ if t in lost_lo and t not in lost_hi}
    lost_only_hi = {t: c_hi[t] for t in differ if t in lost_hi and t not in lost_lo}
    print(f"- differing, HV's gap lost at low only: {len(lost_only_lo)}; classes: {_counts(lost_only_lo)}")
    print(f"- differing, HV's gap lost at high only: {len(lost_only_hi)}; classes: {_counts(lost_only_hi)}")
    print(f"- differing, lost at both (another gap each): {len(differ) - len(lost_only_lo) - len(lost_only_hi)}")


def main(argv: list[str]) -> None:
    if len(argv) < 2 or len(argv) % 2:
        raise SystemExit(__doc__)
    for lo, hi in zip(argv[::2], argv[1::2], strict=True):
        report(Path(lo), Path(hi))


if __name__ == "__main__":
    main(sys.argv[1:])

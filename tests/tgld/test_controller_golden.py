"""Golden decisions: the controller reproduces every recorded decision of every arm (issue 10, latency).

The record (tests/tgld/data/golden_decisions.json) was made with ``make_golden_decisions.py`` from
the controller before its speed-up; the test replays the same episodes and compares every decision:
discrete outputs (action, gap, lane change, blinker, override, candidate feasibility, the commanded
vehicles) exactly, floats to 1e-9 relative. When a change of the model, the scenario, the drivers
or the simulator is intended, regenerate the record with the script and say so in the commit.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from tests.tgld.make_golden_decisions import (
    ARM_EPISODES,
    ARMS,
    EPISODES,
    GOLDEN_PATH,
    EpisodeSpec,
    run_episode,
)

REL_TOL = 1e-9
ABS_TOL = 1e-12  # floats that are 0 in the record (12 significant digits kept)

_FLOAT_KEYS = ("t_s", "p_j", "accel_mps2")
_EXACT_KEYS = ("tick", "action", "gap", "lane_change", "blinker", "override", "extra", "gaps", "feasible")


@pytest.fixture(scope="module")
def golden() -> dict[str, Any]:
    return json.loads(GOLDEN_PATH.read_text(encoding="utf-8"))


def _close(a: Any, b: Any) -> bool:
    """Floats equal to REL_TOL (NaN equals NaN); anything else exactly; lists elementwise."""
    if isinstance(a, list) or isinstance(b, list):
        return isinstance(a, list) and isinstance(b, list) and len(a) == len(b) and all(map(_close, a, b))
    if isinstance(a, float) or isinstance(b, float):
        if a is None or b is None or isinstance(a, bool) or isinstance(b, bool):
            return False
        fa, fb = float(a), float(b)
        return (math.isnan(fa) and math.isnan(fb)) or math.isclose(fa, fb, rel_tol=REL_TOL, abs_tol=ABS_TOL)
    return bool(a == b)


def _mismatches(want: dict[str, Any], got: dict[str, Any], names: list[str]) -> list[str]:
    out = []
    got = dict(got, extra=names.index(got["extra"]) if got["extra"] in names else f"new names {got['extra']}")
    for key in _EXACT_KEYS:
        if want[key] != got[key]:
            out.append(f"{key}: want {want[key]!r}, got {got[key]!r}")
    for key in (*_FLOAT_KEYS, "extra_values", "chosen", "checksum"):
        if not _close(want[key], got[key]):
            out.append(f"{key}: want {want[key]!r}, got {got[key]!r}")
    if sorted(want["commands"]) != sorted(got["commands"]):
        out.append(f"commanded vehicles: want {sorted(want['commands'])}, got {sorted(got['commands'])}")
    else:
        for vid, cmd in want["commands"].items():
            if not _close(cmd, got["commands"][vid]):
                out.append(f"command of {vid}: want {cmd}, got {got['commands'][vid]}")
    return out


def _round_trip(decisions: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The summaries as the record stores them (JSON floats, lists)."""
    return list(json.loads(json.dumps(decisions)))


def test_the_golden_record_covers_every_arm_and_development_seeds_only(golden: dict[str, Any]) -> None:
    runs = {(r["arm"], r["episode"]["seed"]) for r in golden["runs"]}
    assert {arm for arm, _ in runs} == set(ARMS) == {"tgld", "baseline", "static_trust", "tgld_no_reward"}
    assert {seed for _, seed in runs} <= {0, 1, 2, 3}
    assert sum(len(r["decisions"]) for r in golden["runs"]) > 1000
    # The record exercises the game: lane changes, every sub-game kind, overrides, agreements.
    decisions = [d for r in golden["runs"] for d in r["decisions"]]
    names = golden["extra_names"]
    assert sum(d["lane_change"] for d in decisions) == len(golden["runs"])
    kinds = {
        d["extra_values"][names[d["extra"]].split(",").index("game_kind")]
        for d in decisions
        if "game_kind" in names[d["extra"]]
    }
    assert kinds == {0.0, 1.0, 2.0}
    assert any(d["override"] for d in decisions)
    assert any("agreement" in n for n in names)


@pytest.mark.parametrize(("arm", "episode"), [(a, i) for a in ARMS for i in ARM_EPISODES[a]])
def test_the_controller_reproduces_every_golden_decision(golden: dict[str, Any], arm: str, episode: int) -> None:
    spec: EpisodeSpec = EPISODES[episode]
    (run,) = [r for r in golden["runs"] if r["arm"] == arm and r["episode"]["seed"] == spec.seed]
    assert run["episode"] == {
        "seed": spec.seed,
        "gamma": spec.gamma,
        "trust": spec.trust,
        "p_start": spec.p_start,
        "p_end": spec.p_end,
    }
    stored = golden["scenario"]
    scenario = GOLDEN_PATH.parent / stored if "/" not in stored else Path(stored)
    got = _round_trip(run_episode(arm, spec, scenario))
    names = golden["extra_names"]
    for i, (w, g) in enumerate(zip(run["decisions"], got, strict=False)):
        if not _close(w["p_j"], g["p_j"]) or w["tick"] != g["tick"]:
            pytest.fail(
                f"{arm} seed {spec.seed} decision {i}: the inputs changed (tick {w['tick']} / {g['tick']}, "
                f"p_j {w['p_j']} / {g['p_j']}): regenerate with make_golden_decisions.py if intended"
            )
        bad = _mismatches(w, g, names)
        assert not bad, f"{arm} seed {spec.seed} decision {i} (tick {w['tick']}):\n  " + "\n  ".join(bad)
    assert len(got) == len(run["decisions"]), (
        f"{arm} seed {spec.seed}: {len(got)} decisions, golden {len(run['decisions'])}"
    )

"""Observable features of the HV for the trust predictor (paper eq. 10), from a world or from sample rows.

One feature vector per trust update (10 Hz). The same function serves the
online estimator (a ``World``) and training (rows shaped like
``tgld.episode.SAMPLE_COLUMNS``, from the simulator or an exported HIL
``samples.csv``), so what the LSTM saw in training is what it sees live.

Lane occupancy is read from ``lane`` and ``target_lane`` only (a vehicle in
a lane change occupies both), because a CSV row has no lateral plan.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np

from tgld.sim import World
from tgld.vehicle import BLINKER_LEFT, ROLE_HV, ROLE_SV

FEATURE_NAMES = (
    "hv_speed_mps",
    "hv_accel_mps2",
    "lead_gap_m",
    "lead_rel_speed_mps",
    "sv_dx_m",
    "sv_dy_m",
    "sv_rel_speed_mps",
    "sv_blinker_left",
)
"""Feature order of every feature vector."""
N_FEATURES = len(FEATURE_NAMES)

NO_LEADER_GAP_M = 100.0
"""Gap reported when the HV has no leader, and the cap of every gap [m] (beyond it IDM barely reacts)."""
DEFAULT_LENGTH_M = 4.8
"""Body length assumed for rows that carry none (a CSV row) [m]; the scenario's default length."""


class Obs(NamedTuple):
    """The part of a vehicle the features read."""

    role: str
    x_m: float
    y_m: float
    speed_mps: float
    accel_mps2: float
    lane: int
    target_lane: int
    blinker: int
    length_m: float = DEFAULT_LENGTH_M


def _occupies(o: Obs, lane: int) -> bool:
    return o.lane == lane or o.target_lane == lane


def features_of(obs: Sequence[Obs]) -> np.ndarray:
    """The feature vector (float32, ``FEATURE_NAMES`` order) of the HV among ``obs``."""
    hv = sv = None
    for o in obs:
        if o.role == ROLE_HV:
            hv = o
        elif o.role == ROLE_SV:
            sv = o
    if hv is None:
        raise ValueError("no HV among the observed vehicles")
    lead = None
    for o in obs:
        if o is hv or not o.x_m > hv.x_m or not _occupies(o, hv.lane):
            continue
        if lead is None or o.x_m < lead.x_m:
            lead = o
    if lead is None:
        gap, rel = NO_LEADER_GAP_M, 0.0
    else:
        gap = min((lead.x_m - 0.5 * lead.length_m) - (hv.x_m + 0.5 * hv.length_m), NO_LEADER_GAP_M)
        rel = lead.speed_mps - hv.speed_mps
    if sv is None:
        sdx, sdy, srel, blink = NO_LEADER_GAP_M, 0.0, 0.0, 0.0
    else:
        sdx, sdy, srel = sv.x_m - hv.x_m, sv.y_m - hv.y_m, sv.speed_mps - hv.speed_mps
        blink = 1.0 if sv.blinker == BLINKER_LEFT else 0.0
    return np.array([hv.speed_mps, hv.accel_mps2, gap, rel, sdx, sdy, srel, blink], dtype=np.float32)


def observe_world(world: World) -> list[Obs]:
    """The observed vehicles of ``world``."""
    return [
        Obs(v.role, v.x_m, v.y_m, v.speed_mps, v.accel_mps2, v.lane, v.target_lane, v.blinker, v.length_m)
        for v in world.vehicles
    ]


def world_features(world: World) -> np.ndarray:
    """Feature vector of the HV in ``world``."""
    return features_of(observe_world(world))


def _row_obs(r: Mapping[str, Any]) -> Obs:
    return Obs(
        str(r["role"]),
        float(r["x_m"]),
        float(r["y_m"]),
        float(r["speed_mps"]),
        float(r["accel_mps2"]),
        int(float(r["lane"])),
        int(float(r["target_lane"])),
        int(float(r["blinker"])),
    )


def rows_to_tracks(
    rows: Iterable[Mapping[str, Any]], update_dt_s: float = 0.1
) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Per-trial (t_s, features) arrays at the trust rate from sample rows.

    Rows are grouped by ``trial_id`` when the column exists (one trial
    otherwise) and by tick; ticks are thinned to the grid of ``update_dt_s``
    (the rows may be logged at the physics rate).
    """
    trials: dict[str, dict[int, list[Mapping[str, Any]]]] = {}
    for r in rows:
        tid = str(r.get("trial_id", ""))
        trials.setdefault(tid, {}).setdefault(int(float(r["tick"])), []).append(r)
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for tid, by_tick in trials.items():
        ticks = sorted(by_tick)
        times = np.array([float(by_tick[k][0]["t_s"]) for k in ticks])
        if len(ticks) < 2:
            continue
        dt = float(np.median(np.diff(times)))
        stride = max(1, round(update_dt_s / dt)) if dt > 0 else 1
        kept = [k for k in ticks if k % stride == 0]
        feats = [features_of([_row_obs(r) for r in by_tick[k]]) for k in kept]
        out[tid] = (np.array([float(by_tick[k][0]["t_s"]) for k in kept]), np.stack(feats))
    return out


def windows(feats: np.ndarray, history: int, horizon: int, accel_col: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Training pairs from one trial: (history windows [n, history, F], future accelerations [n, horizon]).

    Window i ends at step t = i + history - 1 (inclusive); its target is the
    HV acceleration at steps t+1 .. t+horizon.
    """
    n = feats.shape[0] - history - horizon + 1
    if n <= 0:
        return np.zeros((0, history, feats.shape[1]), np.float32), np.zeros((0, horizon), np.float32)
    idx = np.arange(n)[:, None]
    x = feats[idx + np.arange(history)[None, :]]
    y = feats[idx + history + np.arange(horizon)[None, :], accel_col]
    return x.astype(np.float32), y.astype(np.float32)

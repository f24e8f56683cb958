"""Data for the trust predictor and the style classifier: synthetic trials, or an exported ``samples.csv``.

Synthetic data: trial ``i`` of a seed range draws a style gamma ~ U[0.2, 0.8]
and a latent trust tau ~ U[0, 1] from ``SeedSequence([DATA_TAG, i])``, and
runs ``tgld.study.run_trial`` with a randomised start, sampled at the trust
rate. Disjoint seed ranges give disjoint train, validation, calibration and
evaluation sets, so nothing is fitted on the trials it is judged on.
"""

from __future__ import annotations

import csv
import hashlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tgld.drivers import make_driver
from tgld.scenario import Scenario
from tgld.study import run_trial
from tgld.trust.features import rows_to_tracks

if TYPE_CHECKING:
    from tgld.episode import TrustModel

DATA_TAG = 40_404
"""First entropy word of every synthetic data seed (keeps these trials apart from ``tgld simulate``'s)."""
GAMMA_RANGE = (0.2, 0.8)
"""Range of the synthetic drivers' style [-] (covers the paper's 0.3 / 0.5 / 0.7)."""
TRUST_RANGE = (0.0, 1.0)
"""Range of the synthetic drivers' latent trust [-]."""


@dataclass(frozen=True, slots=True)
class TrialTrack:
    """One trial's HV features at the trust rate, with the driver's latent parameters when known."""

    trial_id: str
    """Identifier (the seed index, or the CSV's trial_id)."""
    t_s: np.ndarray
    """Times [s], shape (n,)."""
    features: np.ndarray
    """Feature vectors, shape (n, N_FEATURES), float32."""
    gamma: float = float("nan")
    """Style of the synthetic driver [-] (NaN for recorded data)."""
    trust: float = float("nan")
    """Latent trust of the synthetic driver [-] (NaN for recorded data)."""
    final_p_j: float = float("nan")
    """p_j at merge completion, when the trial ran with an estimator."""


def synthetic_driver_draw(
    index: int, gammas: tuple[float, ...] | None = None
) -> tuple[np.random.SeedSequence, float, float]:
    """(trial seed, gamma, tau) of synthetic trial ``index``; ``gammas`` restricts gamma to a set."""
    seq = np.random.SeedSequence([DATA_TAG, index])
    rng = np.random.default_rng(seq.spawn(1)[0])
    if gammas is None:
        gamma = float(rng.uniform(*GAMMA_RANGE))
    else:
        gamma = float(gammas[int(rng.integers(len(gammas)))])
    tau = float(rng.uniform(*TRUST_RANGE))
    return seq, gamma, tau


def synthetic_tracks(
    scenario: Scenario,
    indices: range,
    *,
    controller: str = "gap_acceptance",
    gammas: tuple[float, ...] | None = None,
    trust_model_factory: Callable[[], TrustModel] | None = None,
) -> Iterator[TrialTrack]:
    """One ``TrialTrack`` per synthetic trial index, lazily (wrap in tqdm for progress)."""
    stride = scenario.rates.ticks_per_trust_update
    update_dt = 1.0 / scenario.rates.trust_hz
    for i in indices:
        seq, gamma, tau = synthetic_driver_draw(i, gammas)
        tm = trust_model_factory() if trust_model_factory is not None else None
        res = run_trial(scenario, controller, make_driver(gamma, tau), seq, trust_model=tm, sample_every=stride)
        tracks = rows_to_tracks(res.samples, update_dt)
        t, f = tracks[""]
        yield TrialTrack(str(i), t, f, gamma, tau, res.final_p_j)


def read_samples_csv(path: Path, update_dt_s: float = 0.1) -> list[TrialTrack]:
    """Trials of an exported ``samples.csv`` (columns of ``SAMPLE_COLUMNS``, optionally ``trial_id``)."""
    with Path(path).open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    return [TrialTrack(tid, t, f) for tid, (t, f) in sorted(rows_to_tracks(rows, update_dt_s).items())]


def hash_arrays(*arrays: np.ndarray) -> str:
    """SHA-256 of the arrays' float32 bytes and shapes: the data hash recorded with the weights."""
    h = hashlib.sha256()
    for a in arrays:
        a32 = np.ascontiguousarray(a, dtype=np.float32)
        h.update(str(a32.shape).encode())
        h.update(a32.tobytes())
    return h.hexdigest()


def stack_windows(tracks: list[TrialTrack], history: int, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """Every (history window, future accelerations) pair of ``tracks``, concatenated in order."""
    from tgld.trust.features import N_FEATURES, windows

    xs, ys = [], []
    for tr in tracks:
        x, y = windows(tr.features, history, horizon)
        xs.append(x)
        ys.append(y)
    if not xs:
        return np.zeros((0, history, N_FEATURES), np.float32), np.zeros((0, horizon), np.float32)
    return np.concatenate(xs), np.concatenate(ys)


@dataclass(frozen=True, slots=True)
class SyntheticSpec:
    """Which synthetic trials make a data set (recorded in the weights' metadata, so it can be regenerated)."""

    start: int
    """First trial index."""
    stop: int
    """One past the last trial index."""
    controller: str = "gap_acceptance"
    """SV controller that drove the trials."""

    @property
    def indices(self) -> range:
        """The trial indices."""
        return range(self.start, self.stop)

    def to_json(self) -> dict[str, int | str]:
        """JSON-ready dict."""
        return {"start": self.start, "stop": self.stop, "controller": self.controller, "data_tag": DATA_TAG}


def split_tracks(tracks: list[TrialTrack], val_fraction: float, seed: int) -> tuple[list[TrialTrack], list[TrialTrack]]:
    """Split recorded trials into (train, validation) by whole trials (a lone trial is split in time, 80/20)."""
    if len(tracks) == 1:
        tr = tracks[0]
        cut = int(0.8 * len(tr.t_s))
        return [TrialTrack(tr.trial_id, tr.t_s[:cut], tr.features[:cut])], [
            TrialTrack(tr.trial_id, tr.t_s[cut:], tr.features[cut:])
        ]
    order = np.random.default_rng(seed).permutation(len(tracks))
    n_val = max(1, int(round(val_fraction * len(tracks))))
    val = {int(i) for i in order[:n_val]}
    return [t for i, t in enumerate(tracks) if i not in val], [t for i, t in enumerate(tracks) if i in val]

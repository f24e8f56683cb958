"""The learned predictor of the HV's expected action a*_t (paper eq. 10): a small torch LSTM.

This is the only module of ``tgld`` that imports torch (the web process never loads it: docs/protocol_server.md, "Session workers").

The LSTM reads a history window of ``HISTORY_STEPS`` feature vectors
(``tgld.trust.features.FEATURE_NAMES``, at the 10 Hz trust rate, so 2 s of
history, as CS-LSTM's 3 s at 5 Hz in spirit) and outputs, in one pass, the
expected HV accelerations a*_{t+1} .. a*_{t+K} over the whole Monte Carlo
horizon (K = ``HORIZON_STEPS``). Predicting the whole sequence at once is
what lets the estimator encode the history once per update and propagate
its Monte Carlo samples in numpy (eq. 10 is then the double integration of
the sampled accelerations).

Weights ship as ``data/models/trust_lstm.pt`` (a plain state dict, loaded
with ``weights_only=True``) beside ``trust_lstm.json`` (features,
normalisation, window, horizon, data hash, validation error, torch version).
Loading never touches the network; any mismatch raises ``ModelWeightsError``.
"""

from __future__ import annotations

import json
import logging
import math
import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from tgld.errors import ModelWeightsError
from tgld.trust.features import FEATURE_NAMES, N_FEATURES

logger = logging.getLogger(__name__)

MODELS_DIR = Path(__file__).resolve().parent.parent.parent / "data" / "models"
"""Where shipped weights live."""
DEFAULT_WEIGHTS = MODELS_DIR / "trust_lstm.pt"
"""The shipped predictor weights."""
FORMAT_VERSION = 1
"""Version of the weights/metadata layout; bumped when it changes."""

HISTORY_STEPS = 20
"""History window [updates] = 2.0 s at 10 Hz."""
HORIZON_STEPS = 20
"""Prediction horizon [updates] = 2.0 s at 10 Hz (the issue asks H >= 2 s)."""
HIDDEN_UNITS = 32
"""LSTM hidden size: half of CS-LSTM's 64, enough for 8 features and cheap at batch 1."""
STEP_S = 0.1
"""Time between two feature vectors [s] (the trust rate)."""
ACCEL_COL = FEATURE_NAMES.index("hv_accel_mps2")
"""Column of the HV acceleration in a feature vector."""


class AccelLstm(nn.Module):
    """LSTM encoder over the history plus a linear head giving K future accelerations [m/s^2].

    The head predicts the change from the last observed acceleration (the
    constant-acceleration continuation is the network's zero), so an
    untrained or unsure network falls back to a sensible prediction
    instead of to 0. ``Predictor`` and ``train`` add the last acceleration.
    """

    def __init__(self, n_features: int = N_FEATURES, hidden: int = HIDDEN_UNITS, horizon: int = HORIZON_STEPS):
        super().__init__()
        self.lstm = nn.LSTM(n_features, hidden, batch_first=True)
        self.head = nn.Linear(hidden, horizon)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (batch, history, features), normalised; returns (batch, horizon) changes of acceleration [m/s^2]."""
        _, (h, _) = self.lstm(x)
        out: torch.Tensor = self.head(h[-1])
        return out


@dataclass(frozen=True, slots=True)
class PredictorMeta:
    """What the weights were trained on and how well they did."""

    features: tuple[str, ...]
    """Feature names, in input order."""
    feature_mean: tuple[float, ...]
    """Normalisation: mean of each feature on the training set."""
    feature_std: tuple[float, ...]
    """Normalisation: std of each feature on the training set (floored)."""
    history_steps: int
    """History window [updates]."""
    horizon_steps: int
    """Output horizon [updates]."""
    step_s: float
    """Time between updates [s]."""
    hidden_units: int
    """LSTM hidden size."""
    extra: dict[str, Any]
    """Data source, hashes, validation figures, versions (free form, JSON)."""

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict."""
        return {
            "format_version": FORMAT_VERSION,
            "features": list(self.features),
            "feature_mean": list(self.feature_mean),
            "feature_std": list(self.feature_std),
            "history_steps": self.history_steps,
            "horizon_steps": self.horizon_steps,
            "step_s": self.step_s,
            "hidden_units": self.hidden_units,
            **self.extra,
        }


class Predictor:
    """A loaded predictor: normalises a window and returns a*_{t+1..t+K} as float32 [m/s^2]."""

    def __init__(self, model: AccelLstm, meta: PredictorMeta):
        self.model = model.eval()
        self.meta = meta
        self.history = meta.history_steps
        self.horizon = meta.horizon_steps
        self.step_s = meta.step_s
        self._mean = np.asarray(meta.feature_mean, np.float32)
        self._inv_std = (1.0 / np.asarray(meta.feature_std, np.float32)).astype(np.float32)

    def predict(self, window: np.ndarray) -> np.ndarray:
        """Expected accelerations [m/s^2], shape (horizon,), for one window of shape (history, features)."""
        w = np.asarray(window, np.float32)
        x = (w - self._mean) * self._inv_std
        with torch.inference_mode():
            out = self.model(torch.from_numpy(x[None]))
        return np.asarray(out.numpy()[0] + w[-1, ACCEL_COL], np.float32)

    def predict_batch(self, windows: np.ndarray, batch: int = 4096) -> np.ndarray:
        """Expected accelerations, shape (n, horizon), for windows of shape (n, history, features)."""
        w = np.asarray(windows, np.float32)
        x = (w - self._mean) * self._inv_std
        outs = []
        with torch.inference_mode():
            for i in range(0, len(x), batch):
                outs.append(
                    self.model(torch.from_numpy(x[i : i + batch])).numpy() + w[i : i + batch, -1, ACCEL_COL, None]
                )
        return np.concatenate(outs) if outs else np.zeros((0, self.horizon), np.float32)


def seed_everything(seed: int) -> None:
    """Seed torch (and its deterministic algorithms) for a reproducible training run."""
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True)


@dataclass(frozen=True, slots=True)
class TrainResult:
    """What a training run produced."""

    predictor: Predictor
    """The trained predictor."""
    train_loss: tuple[float, ...]
    """Training MSE of each epoch [(m/s^2)^2]."""
    val_loss: tuple[float, ...]
    """Validation MSE after each epoch [(m/s^2)^2]; the first entry is before training."""


def normalisation(x_train: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-feature mean and std over every step of the training windows (std floored at 1e-3)."""
    flat = x_train.reshape(-1, x_train.shape[-1]).astype(np.float64)
    return flat.mean(0), np.maximum(flat.std(0), 1e-3)


def train(
    x_train: np.ndarray,
    y_train: np.ndarray,
    x_val: np.ndarray,
    y_val: np.ndarray,
    *,
    epochs: int = 12,
    batch_size: int = 256,
    lr: float = 3e-3,
    seed: int = 0,
    hidden: int = HIDDEN_UNITS,
    progress: bool = False,
    extra: dict[str, Any] | None = None,
) -> TrainResult:
    """Train an ``AccelLstm`` with Adam on MSE; returns the predictor with the epoch with the lowest validation loss."""
    seed_everything(seed)
    mean, std = normalisation(x_train)
    meta = PredictorMeta(
        tuple(FEATURE_NAMES),
        tuple(float(m) for m in mean),
        tuple(float(s) for s in std),
        int(x_train.shape[1]),
        int(y_train.shape[1]),
        STEP_S,
        hidden,
        dict(extra or {}),
    )
    model = AccelLstm(x_train.shape[2], hidden, y_train.shape[1])
    xt = torch.from_numpy(((x_train - mean) / std).astype(np.float32))
    yt = torch.from_numpy((y_train - x_train[:, -1, ACCEL_COL, None]).astype(np.float32))
    xv = torch.from_numpy(((x_val - mean) / std).astype(np.float32))
    yv = torch.from_numpy((y_val - x_val[:, -1, ACCEL_COL, None]).astype(np.float32))
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, epochs))
    gen = torch.Generator().manual_seed(seed)

    def val_mse() -> float:
        model.eval()
        with torch.inference_mode():
            tot = 0.0
            for i in range(0, len(xv), 8192):
                tot += float(((model(xv[i : i + 8192]) - yv[i : i + 8192]) ** 2).sum())
        model.train()
        return tot / max(1, yv.numel())

    best_state = {k: v.clone() for k, v in model.state_dict().items()}
    val_hist = [val_mse()]
    best = val_hist[0]
    train_hist = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=epochs, desc="train-predictor", unit="epoch")
    for _ in range(epochs):
        perm = torch.randperm(len(xt), generator=gen)
        tot, n = 0.0, 0
        for i in range(0, len(perm), batch_size):
            idx = perm[i : i + batch_size]
            opt.zero_grad()
            loss = ((model(xt[idx]) - yt[idx]) ** 2).mean()
            loss.backward()
            nn.utils.clip_grad_norm_(model.parameters(), 1.0)
            opt.step()
            tot += loss.item() * len(idx)
            n += len(idx)
        sched.step()
        train_hist.append(tot / max(1, n))
        v = val_mse()
        val_hist.append(v)
        if v < best:
            best = v
            best_state = {k: t.clone() for k, t in model.state_dict().items()}
        if bar is not None:
            bar.update(1)
            bar.set_postfix(train=f"{train_hist[-1]:.4f}", val=f"{v:.4f}")
    if bar is not None:
        bar.close()
    model.load_state_dict(best_state)
    return TrainResult(Predictor(model, meta), tuple(train_hist), tuple(val_hist))


def rmse_by_step(pred: np.ndarray, y: np.ndarray) -> np.ndarray:
    """RMSE of each horizon step [m/s^2], shape (horizon,)."""
    return np.asarray(np.sqrt(np.mean((np.asarray(pred, np.float64) - y) ** 2, axis=0)), np.float64)


def constant_accel_baseline(x: np.ndarray, horizon: int, accel_col: int = 1) -> np.ndarray:
    """The constant-acceleration baseline: the last observed acceleration held over the horizon."""
    return np.repeat(x[:, -1, accel_col][:, None], horizon, axis=1)


def save(predictor: Predictor, weights_path: Path = DEFAULT_WEIGHTS) -> Path:
    """Write the state dict and the metadata JSON beside it; returns the JSON path."""
    weights_path = Path(weights_path)
    weights_path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(predictor.model.state_dict(), weights_path)
    meta = predictor.meta.to_json()
    meta["torch_version"] = torch.__version__
    meta["python_version"] = platform.python_version()
    meta["weights_file"] = weights_path.name
    json_path = weights_path.with_suffix(".json")
    json_path.write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    return json_path


def _require(cond: bool, path: Path, msg: str) -> None:
    if not cond:
        raise ModelWeightsError(f"predictor weights {path}: {msg}")


def load(weights_path: Path = DEFAULT_WEIGHTS) -> Predictor:
    """Load shipped weights and check them against their metadata and this code; no network, no fallback."""
    weights_path = Path(weights_path)
    json_path = weights_path.with_suffix(".json")
    hint = "train them with `tgld train-predictor`"
    _require(weights_path.is_file(), weights_path, f"file not found; {hint}")
    _require(json_path.is_file(), weights_path, f"metadata {json_path.name} not found; {hint}")
    try:
        meta = json.loads(json_path.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ModelWeightsError(f"predictor metadata {json_path}: unreadable ({err})") from None
    _require(
        meta.get("format_version") == FORMAT_VERSION,
        weights_path,
        f"format_version {meta.get('format_version')!r}, expected {FORMAT_VERSION}",
    )
    _require(
        tuple(meta.get("features", ())) == FEATURE_NAMES,
        weights_path,
        f"trained on features {meta.get('features')!r}, this code computes {list(FEATURE_NAMES)!r}; {hint}",
    )
    n = len(FEATURE_NAMES)
    for key in ("feature_mean", "feature_std"):
        vals = meta.get(key, [])
        _require(
            len(vals) == n and all(math.isfinite(v) for v in vals), weights_path, f"{key} must hold {n} finite numbers"
        )
    _require(all(s > 0 for s in meta["feature_std"]), weights_path, "feature_std must be positive")
    for key in ("history_steps", "horizon_steps", "hidden_units"):
        _require(isinstance(meta.get(key), int) and meta[key] > 0, weights_path, f"{key} must be a positive integer")
    _require(
        abs(float(meta.get("step_s", -1.0)) - STEP_S) < 1e-9,
        weights_path,
        f"step_s {meta.get('step_s')!r}, expected {STEP_S}",
    )
    try:
        state = torch.load(weights_path, map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many types for a corrupt file; all mean the same to the user
        raise ModelWeightsError(
            f"predictor weights {weights_path}: cannot be read ({type(err).__name__}: {err})"
        ) from None
    model = AccelLstm(n, meta["hidden_units"], meta["horizon_steps"])
    try:
        model.load_state_dict(state, strict=True)
    except (RuntimeError, TypeError, AttributeError) as err:
        raise ModelWeightsError(
            f"predictor weights {weights_path}: do not match the metadata's architecture ({err})"
        ) from None
    pm = PredictorMeta(
        FEATURE_NAMES,
        tuple(meta["feature_mean"]),
        tuple(meta["feature_std"]),
        meta["history_steps"],
        meta["horizon_steps"],
        float(meta["step_s"]),
        meta["hidden_units"],
        {
            k: v
            for k, v in meta.items()
            if k
            not in {
                "features",
                "feature_mean",
                "feature_std",
                "history_steps",
                "horizon_steps",
                "step_s",
                "hidden_units",
                "format_version",
            }
        },
    )
    logger.debug("loaded predictor %s (val RMSE %s)", weights_path, meta.get("val_rmse_mps2"))
    return Predictor(model, pm)


def set_single_thread() -> None:
    """Run torch on one core (the estimator's latency budget is for one core)."""
    torch.set_num_threads(1)

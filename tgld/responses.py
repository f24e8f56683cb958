"""Synthetic questionnaire answers: how a synthetic participant fills in a Likert scale.

Pure: item specifications, a latent value in [0, 1] and an injected
generator in, raw integer answers out. Scoring is NOT done here: the shell
(``tgld simulate``) scores the answers with the live study's own code
(``questionnaires.scoring``), so synthetic and live scores are made alike.

Response model (a latent-trait model with noise, as for the live
instruments' published scoring; docs/drivers.md):

- the respondent's latent value ``theta`` in [0, 1] (trust tau for the
  Jian checklist, aggressiveness for the DBQ scale) is the normalised item
  mean they would give without noise;
- one response-occasion shift ``u ~ N(0, sd_occasion)`` per filled-in
  questionnaire (mood, acquiescence), shared by its items;
- each item adds its own ``e_i ~ N(0, sd_item)``;
- a reverse-keyed item is answered on the mirrored latent, ``1 - theta``;
- the answer is ``min + round((points - 1) * clip(theta + u + e_i, 0, 1))``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class LikertSpec:
    """What the response model needs to know about one Likert item."""

    item_id: str
    """Item id (the instrument's)."""
    reverse: bool
    """Reverse-keyed: high agreement means low on the construct."""
    points: int
    """Number of scale points (7 for Jian et al., 6 for the DBQ)."""
    minimum: int
    """Lowest answer (1)."""


@dataclass(frozen=True, slots=True)
class ResponseModel:
    """Noise of the synthetic answers."""

    sd_occasion: float = 0.05
    """Std of the shift shared by all items of one questionnaire [normalised units]."""
    sd_item: float = 0.12
    """Std of each item's own noise [normalised units]; with 12 items the item mean's std is
    0.035, so the Jian score's noise is ~0.06 around tau (Cronbach's alpha of the checklist is
    about 0.9 in published samples, i.e. most variance is the latent's)."""


def likert_answers(
    theta: float, items: Sequence[LikertSpec], rng: np.random.Generator, model: ResponseModel | None = None
) -> dict[str, int]:
    """Raw answers of a respondent with latent ``theta`` in [0, 1] to ``items``."""
    if not 0.0 <= theta <= 1.0:
        raise ValueError(f"theta: must be in [0, 1], got {theta!r}")
    m = model if model is not None else ResponseModel()
    u = m.sd_occasion * rng.standard_normal()
    out: dict[str, int] = {}
    for it in items:
        base = 1.0 - theta if it.reverse else theta
        x = min(1.0, max(0.0, base + u + m.sd_item * rng.standard_normal()))
        out[it.item_id] = it.minimum + int(round((it.points - 1) * x))
    return out

"""What a session loop is configured with: its timing parameters and the factories of its models."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from tgld.episode import TrustModel
from tgld.hv_input import PedalParams


@dataclass(frozen=True, slots=True)
class RuntimeParams:
    """Timing and behaviour of a session loop."""

    deadman_timeout_s: float = 0.5
    """Release all keys after this long without an input message [s]."""
    max_catchup_ticks: int = 3
    """Late ticks run back to back before missed deadlines are dropped."""
    pull_over_decel_mps2: float = 3.0
    """Deceleration applied to the HV after a trial ends [m/s^2]."""
    render_every_ticks: int = 1
    """Push the world to the view every this many ticks."""
    pedals: PedalParams = field(default_factory=PedalParams)
    """Keyboard pedal ramps and pedal-to-acceleration map."""


TrustFactory = Callable[[float], TrustModel]
"""Makes the trust model for an HV of style gamma."""
StyleRefiner = Callable[[npt.NDArray[np.float64]], float]
"""gamma read from a drive's trust-feature track (rows of ``tgld.trust.features.FEATURE_NAMES`` at the trust rate)."""

"""The coalition game of TGLD (paper Sec. II-A, eqs. 1-3) and its two-vehicle sub-games.

A multi-vehicle conflict is split into two-vehicle sub-games, one per candidate gap of the
target lane: the SV against the gap's follower (the FV, the vehicle that must let the SV in).
Following Fu et al. (TR-C 2023) and Hang et al. (T-ITS 2022), the kind of sub-game depends on
the follower:

- AV follower (AV3): a **cooperative** game. The two AVs may make a binding agreement on a joint
  action (a_SV, a_AV); the agreement is accepted only if it is individually rational (eq. 2)
  and group rational (eq. 3), and the partner then really executes it.
- HV follower: a **non-cooperative** Stackelberg game with the SV as leader. The HV's response
  is its logit response (eq. 6) to its own eq. (4) payoff; the SV anticipates it and weighs the
  HV's payoff into the coalition by the trust p_j (eq. 1).

All functions are pure and vectorised over the SV's actions (axis -2) and the follower's
responses (axis -1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from tgld.payoffs import logit_probs

RATIONALITY_TOL = 1e-9
"""Numerical tolerance of the rationality checks [-]."""


def coalition_value(u_av: npt.ArrayLike, u_hv: npt.ArrayLike = (), p_hv: npt.ArrayLike = ()) -> float:
    """Eq. (1): v(Omega) = sum over AVs of u_i + sum over HVs of p_j u_j [-].

    ``u_av``: payoffs of the AVs in the coalition; ``u_hv`` and ``p_hv``: payoffs and trusts
    (each in [0, 1]) of the HVs.
    """
    u_h = np.asarray(u_hv, dtype=float)
    p_h = np.asarray(p_hv, dtype=float)
    if u_h.shape != p_h.shape:
        raise ValueError("u_hv and p_hv must have the same shape")
    if np.any((p_h < 0.0) | (p_h > 1.0)):
        raise ValueError("every trust p_j must lie in [0, 1]")
    return float(np.sum(np.asarray(u_av, dtype=float)) + np.sum(p_h * u_h))


def individually_rational(allocation: npt.ArrayLike, standalone: npt.ArrayLike, tol: float = RATIONALITY_TOL) -> bool:
    """Eq. (2): every member gets at least what it would get outside the coalition.

    ``standalone[i]`` is v(Omega \\ {V_i}) read as the paper defines it, "the payoff if V_i
    does not participate in the coalition": V_i's payoff at the disagreement point.
    """
    a = np.asarray(allocation, dtype=float)
    s = np.asarray(standalone, dtype=float)
    return bool(np.all(a >= s - tol))


def group_rational(allocation: npt.ArrayLike, value: float, tol: float = RATIONALITY_TOL) -> bool:
    """Eq. (3): the allocation shares out exactly the coalition's value, sum u_i = v(Omega)."""
    return bool(abs(float(np.sum(np.asarray(allocation, dtype=float))) - value) <= tol * max(1.0, abs(value)))


@dataclass(frozen=True, slots=True)
class AgreementCheck:
    """Outcome of checking a proposed coalition agreement."""

    accepted: bool
    """True when the agreement is individually and group rational."""
    reason: str
    """Why it was refused; empty when accepted."""


def check_agreement(
    allocation: npt.ArrayLike, standalone: npt.ArrayLike, value: float, tol: float = RATIONALITY_TOL
) -> AgreementCheck:
    """Accept an agreement only if it satisfies eq. (2) and eq. (3) (paper Sec. II-A)."""
    if not group_rational(allocation, value, tol):
        return AgreementCheck(False, f"group rationality: sum u_i = {float(np.sum(allocation)):.6g} != v = {value:.6g}")
    a = np.asarray(allocation, dtype=float)
    s = np.asarray(standalone, dtype=float)
    bad = np.flatnonzero(a < s - tol)
    if bad.size:
        i = int(bad[0])
        return AgreementCheck(False, f"individual rationality: member {i} gets {a[i]:.6g} < {s[i]:.6g} outside")
    return AgreementCheck(True, "")


@dataclass(frozen=True, slots=True)
class StackelbergSolution:
    """The SV-led non-cooperative sub-game against an HV, for every SV action."""

    probs: np.ndarray
    """P(response | SV action), eq. (6); shape (..., A, F)."""
    e_u_sv: np.ndarray
    """Expected SV payoff per SV action under the predicted response; shape (..., A)."""
    e_u_fv: np.ndarray
    """Expected HV payoff per SV action; shape (..., A)."""
    value: np.ndarray
    """Coalition value per SV action, eq. (1) with the HV weighted by p_j; shape (..., A)."""


def trust_weighted_response(
    u_fv: npt.NDArray[np.float64], u_sv: npt.NDArray[np.float64], beta: float, p_j: float
) -> npt.NDArray[np.float64]:
    """The HV's predicted response, a trust-weighted mixture of a cooperative and a selfish follower.

    ``P(a_FV | a_SV) = p_j softmax_beta(U_FV + U_SV) + (1 - p_j) softmax_beta(U_FV)`` along the
    last axis. With weight p_j the HV answers as a member of the coalition, maximising the pair's
    value (paper, agreement 2: "if an HV has a high level of trust in an AV, the cooperative
    behavior needs to be considered"); otherwise it is the self-interested logit follower of
    eq. (6). p_j = 0 gives the non-cooperative response, p_j = 1 the cooperative one. Each
    component sums to 1 over the responses, so the mixture does too.
    """
    if not 0.0 <= p_j <= 1.0:
        raise ValueError(f"p_j must lie in [0, 1], got {p_j!r}")
    selfish = logit_probs(u_fv, beta, axis=-1)  # eq. (6)
    if p_j == 0.0:
        return selfish
    coop = logit_probs(np.asarray(u_fv, dtype=float) + np.asarray(u_sv, dtype=float), beta, axis=-1)
    return p_j * coop + (1.0 - p_j) * selfish


def stackelberg(
    u_sv: npt.NDArray[np.float64],
    u_fv: npt.NDArray[np.float64],
    beta: float,
    p_j: float,
    u_fv_ref: float | npt.NDArray[np.float64] = 0.0,
    *,
    p_response: float = 0.0,
    u_sv_response: npt.NDArray[np.float64] | None = None,
    probs: npt.NDArray[np.float64] | None = None,
) -> StackelbergSolution:
    """Solve the SV-led sub-game against an HV follower.

    ``u_sv``, ``u_fv``: payoffs of the SV and the HV for each (SV action, HV response), shape
    (..., A, F); ``beta``: the HV's logit temperature; ``p_j``: its trust as weighted in the
    coalition value, eq. (1). The HV's payoff enters eq. (1) relative to ``u_fv_ref``, its
    expected payoff if the SV did not come into its gap, so that sub-games of different gaps
    stay comparable (the constant does not change the choice within a gap).

    ``p_response`` weighs the cooperative component of the HV's predicted response
    (``trust_weighted_response``), which maximises ``u_fv + u_sv_response`` (``u_sv_response``
    defaults to ``u_sv``). With ``p_response = 0`` the HV is the purely selfish follower of eq. (6).
    ``probs``: that response when the caller has already computed it (it is then not recomputed).
    """
    if probs is None:
        coop_sv = u_sv if u_sv_response is None else u_sv_response
        probs = trust_weighted_response(u_fv, coop_sv, beta, p_response)
    e_sv = (probs * u_sv).sum(axis=-1)
    e_fv = (probs * u_fv).sum(axis=-1)
    value = e_sv + p_j * (e_fv - u_fv_ref)  # eq. (1), two-member coalition {SV, HV}
    return StackelbergSolution(probs, e_sv, e_fv, value)


@dataclass(frozen=True, slots=True)
class CooperativeSolution:
    """The AV-AV cooperative sub-game, for every SV action."""

    response: np.ndarray
    """The partner's action index per SV action (the agreed one, else its best response); shape (A,)."""
    agreed: np.ndarray
    """Whether an agreement (eqs. 2-3 satisfied) exists for the SV action; shape (A,)."""
    u_sv: np.ndarray
    """SV payoff per SV action at the partner's response; shape (A,)."""
    u_av: np.ndarray
    """Partner payoff per SV action at its response; shape (A,)."""
    value: np.ndarray
    """Coalition value eq. (1) per SV action (partner relative to ``u_av_ref``); shape (A,)."""
    disagreement: tuple[float, float]
    """(SV, partner) payoffs at the disagreement point: the non-cooperative outcome [-]."""
    unconstrained_refused: bool
    """True when the joint action of highest value broke individual rationality and was refused."""


def cooperative(
    u_sv: npt.ArrayLike, u_av: npt.ArrayLike, feasible: npt.ArrayLike | None = None, u_av_ref: float = 0.0
) -> CooperativeSolution:
    """Solve the cooperative sub-game of the SV and a partner AV.

    ``u_sv``, ``u_av``: payoffs for each (SV action, partner action), shape (A, F);
    ``feasible``: mask of joint actions that may be taken (not predicted to collide), shape
    (A, F) or (A,).

    Disagreement point (what each gets without a binding agreement): the SV leads and the
    partner best-responds, as in the non-cooperative game. An agreement (a, f) is individually
    rational (eq. 2) when each AV gets at least its disagreement payoff; with no side payments
    the allocation is the pair of payoffs, so eq. (3) holds by construction (``check_agreement``
    verifies it for the chosen one). For each SV action the agreement is the individually
    rational partner action of highest coalition value; without one, the partner plays its
    best response. An SV action with no feasible partner action gets value -inf.
    """
    u_s = np.asarray(u_sv, dtype=float)
    u_a = np.asarray(u_av, dtype=float)
    n_a, n_f = u_s.shape
    if feasible is None:
        feas = np.ones((n_a, n_f), dtype=bool)
    else:
        feas = np.asarray(feasible, dtype=bool)
        if feas.ndim == 1:
            feas = np.broadcast_to(feas[:, None], (n_a, n_f))
    idx = np.arange(n_a)
    br = np.where(feas, u_a, -np.inf).argmax(axis=1)
    ok_a = feas[idx, br]
    sv_at_br = np.where(ok_a, u_s[idx, br], -np.inf)
    a_d = int(sv_at_br.argmax())
    f_d = int(br[a_d])
    d_sv, d_av = float(u_s[a_d, f_d]), float(u_a[a_d, f_d])
    joint = u_s + u_a  # eq. (1) for the coalition {SV, AV}
    ir = (u_s >= d_sv - RATIONALITY_TOL) & (u_a >= d_av - RATIONALITY_TOL) & feas  # eq. (2)
    masked = np.where(ir, joint, -np.inf)
    f_coop = masked.argmax(axis=1)
    agreed = np.isfinite(masked[idx, f_coop])
    response = np.where(agreed, f_coop, br)
    u_sv_r = u_s[idx, response]
    u_av_r = u_a[idx, response]
    value = np.where(agreed | ok_a, u_sv_r + (u_av_r - u_av_ref), -np.inf)
    # Was the best joint action refused for breaking eq. (2)?
    a_u, f_u = divmod(int(np.where(feas, joint, -np.inf).argmax()), n_f)
    refused = bool(feas[a_u, f_u]) and not bool(ir[a_u, f_u])
    return CooperativeSolution(response, agreed, u_sv_r, u_av_r, value, (d_sv, d_av), refused)


__all__ = [
    "AgreementCheck",
    "CooperativeSolution",
    "StackelbergSolution",
    "check_agreement",
    "coalition_value",
    "cooperative",
    "group_rational",
    "individually_rational",
    "stackelberg",
    "trust_weighted_response",
]

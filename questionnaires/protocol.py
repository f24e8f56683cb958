"""The study session as data: the protocol file, its schema, and the page sequence.

A protocol (``data/protocols/default.yaml``) lists the pages a participant
goes through, the way oTree treats a session as a page sequence. The
``blocks`` entry expands to one block of trials per condition, in the
counterbalanced order, each trial followed by the trust questionnaire.
``expand_steps`` flattens it into numbered ``Step`` records; a session
resumes at the first step it has not completed (``resume_step``).

Everything here is pure: the server stores the participant index, the
completed step indices and the answers; these functions only compute.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from questionnaires._files import load_validated
from questionnaires.errors import InstrumentError, ProtocolError
from questionnaires.instrument import CheckboxItem, load_instrument

logger = logging.getLogger(__name__)

_DRAFT_NOTICES_GIVEN: set[tuple[str, tuple[str, ...]]] = set()
"""(protocol id, draft instruments) already noticed in this process: the notice is given once per start."""

PROTOCOLS_DIR = Path(__file__).resolve().parent.parent / "data" / "protocols"
"""Directory of the shipped protocol files."""
DEFAULT_PROTOCOL_PATH = PROTOCOLS_DIR / "default.yaml"
"""The shipped default protocol."""

StepKind = Literal["consent", "questionnaire", "practice", "trial", "end"]
"""Kinds of page a participant sees."""

_STRICT = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True, strict=True)
_Id = Annotated[str, Field(pattern=r"^[a-z][a-z0-9_]*$", max_length=64)]
_Unit = Annotated[float, Field(ge=0.0, le=1.0)]


class ConsentPage(BaseModel):
    """The consent page: an instrument with a required checkbox."""

    model_config = _STRICT
    kind: Literal["consent"]
    instrument: _Id


class QuestionnairePage(BaseModel):
    """One questionnaire page."""

    model_config = _STRICT
    kind: Literal["questionnaire"]
    instrument: _Id


class PracticePage(BaseModel):
    """Practice drives, not analysed as trials.

    ``questionnaire`` optionally follows each practice drive (none by default:
    practice is for learning the controls, and its ratings would not be analysed).
    """

    model_config = _STRICT
    kind: Literal["practice"]
    drives: int = Field(ge=1, le=10)
    condition: _Id
    questionnaire: _Id | None = None


class BlocksPage(BaseModel):
    """Placeholder in the sequence where the trial blocks go; expanded by ``expand_steps``."""

    model_config = _STRICT
    kind: Literal["blocks"]


class EndPage(BaseModel):
    """The last page."""

    model_config = _STRICT
    kind: Literal["end"]
    message: Annotated[str, Field(min_length=1)]


Page = Annotated[ConsentPage | QuestionnairePage | PracticePage | BlocksPage | EndPage, Field(discriminator="kind")]


class OrderSpec(BaseModel):
    """Condition order across participants.

    ``ab_ba``: participants with an even index get ``conditions`` as listed
    (AB), odd ones the reverse (BA). ``fixed``: everyone gets ``conditions``
    as listed.
    """

    model_config = _STRICT
    scheme: Literal["ab_ba", "fixed"]


class BlocksSpec(BaseModel):
    """The trial blocks: one block per condition, ``trials_per_condition`` trials each."""

    model_config = _STRICT
    conditions: list[_Id] = Field(min_length=1)
    trials_per_condition: int = Field(ge=1, le=100)
    order: OrderSpec
    questionnaire_after_trial: _Id


class TrustSpec(BaseModel):
    """Trust group of a trial from its questionnaire's normalised score: high if score >= threshold."""

    model_config = _STRICT
    instrument: _Id
    threshold_normalised: _Unit


class StyleSpec(BaseModel):
    """Driving-style factor gamma from the style scale's normalised score.

    ``cut_points_normalised`` split [0, 1] into ``len(gammas)`` bands; a score
    equal to a cut point falls in the upper band.
    """

    model_config = _STRICT
    instrument: _Id
    cut_points_normalised: list[_Unit] = Field(min_length=1)
    gammas: list[_Unit]
    labels: list[_Id]

    @model_validator(mode="after")
    def _bands(self) -> StyleSpec:
        cuts = self.cut_points_normalised
        if any(not 0.0 < c < 1.0 for c in cuts) or any(b <= a for a, b in zip(cuts, cuts[1:], strict=False)):
            raise ValueError("cut_points_normalised must be strictly increasing and inside (0, 1)")
        if len(self.gammas) != len(cuts) + 1:
            raise ValueError(f"gammas: need {len(cuts) + 1} values (one per band), got {len(self.gammas)}")
        if len(self.labels) != len(self.gammas):
            raise ValueError(f"labels: need {len(self.gammas)} labels (one per band), got {len(self.labels)}")
        if any(b <= a for a, b in zip(self.gammas, self.gammas[1:], strict=False)):
            # A higher aggressive-driving score must never give a more defensive gamma (eq. 4).
            raise ValueError("gammas must be strictly increasing")
        return self


class InterruptedTrialSpec(BaseModel):
    """What happens to a trial cut off by a disconnect.

    ``repeat``: the same trial step runs again, up to ``max_attempts`` attempts
    in all, then the session continues. ``continue``: the session goes on at
    the next step (the trial's questionnaire, if any); the trial stays marked
    interrupted so the analysis can drop it.
    """

    model_config = _STRICT
    policy: Literal["repeat", "continue"]
    max_attempts: int = Field(default=3, ge=1, le=10)


class CollidedTrialSpec(BaseModel):
    """What happens after a drive that ended in a collision (the trial's status is ``collision``).

    ``continue`` (the default): the session goes on as after any finished
    drive (the trial's questionnaire, if any, then the next drive); the
    collision is a result the analysis counts. ``repeat``: the same drive step
    runs again after the break screen, up to ``max_attempts`` attempts in all
    (interrupted ones included), then the session continues.
    """

    model_config = _STRICT
    policy: Literal["repeat", "continue"] = "continue"
    max_attempts: int = Field(default=3, ge=1, le=10)


class Protocol(BaseModel):
    """A validated protocol."""

    model_config = _STRICT
    id: _Id
    version: int = Field(ge=1)
    title: Annotated[str, Field(min_length=1)]
    description: str = ""
    sequence: list[Page] = Field(min_length=2)
    blocks: BlocksSpec
    trust: TrustSpec
    style: StyleSpec
    interrupted_trial: InterruptedTrialSpec
    collided_trial: CollidedTrialSpec = Field(default_factory=CollidedTrialSpec)

    @model_validator(mode="after")
    def _shape(self) -> Protocol:
        kinds = [p.kind for p in self.sequence]
        if kinds.count("blocks") != 1:
            raise ValueError("sequence: needs exactly one 'blocks' entry")
        if kinds.count("end") != 1 or kinds[-1] != "end":
            raise ValueError("sequence: needs exactly one 'end' entry, and it must come last")
        if kinds.count("consent") > 1 or ("consent" in kinds and kinds[0] != "consent"):
            raise ValueError("sequence: the consent page, if any, must come first and only once")
        conds = self.blocks.conditions
        if len(set(conds)) != len(conds):
            raise ValueError("blocks.conditions: conditions must be unique")
        if self.blocks.order.scheme == "ab_ba" and len(conds) != 2:
            raise ValueError(f"blocks.order: scheme ab_ba needs exactly 2 conditions, got {len(conds)}")
        # gamma feeds the controller from the first drive on, so the style scale must come before it.
        first_drive = next(i for i, p in enumerate(self.sequence) if p.kind in ("practice", "blocks"))
        style_at = [
            i
            for i, p in enumerate(self.sequence)
            if isinstance(p, QuestionnairePage) and p.instrument == self.style.instrument
        ]
        if not style_at or style_at[0] > first_drive:
            raise ValueError(
                f"style.instrument: {self.style.instrument!r} must be a questionnaire page before the first drive"
            )
        if self.blocks.questionnaire_after_trial != self.trust.instrument:
            raise ValueError(
                f"trust.instrument: {self.trust.instrument!r} must be the blocks.questionnaire_after_trial "
                f"({self.blocks.questionnaire_after_trial!r}); trust groups come from the post-trial questionnaire"
            )
        return self

    def instrument_ids(self) -> list[str]:
        """Every instrument id the protocol uses, in first-use order."""
        ids: list[str] = []
        for p in self.sequence:
            if isinstance(p, ConsentPage | QuestionnairePage):
                ids.append(p.instrument)
            elif isinstance(p, PracticePage) and p.questionnaire is not None:
                ids.append(p.questionnaire)
            elif isinstance(p, BlocksPage):
                ids.append(self.blocks.questionnaire_after_trial)
        return list(dict.fromkeys(ids))

    @property
    def end_message(self) -> str:
        """Text of the end page."""
        return next(p.message for p in self.sequence if isinstance(p, EndPage))


@dataclass(frozen=True, slots=True)
class Step:
    """One page of a participant's session."""

    index: int
    """Position in the session, 0-based; the resume key."""
    kind: StepKind
    """What the page is."""
    key: str
    """Stable readable name, unique in the session (for example ``trial:b1:t2``)."""
    instrument_id: str | None = None
    """Instrument shown (consent and questionnaire steps)."""
    condition: str | None = None
    """SV controller condition (trial and practice steps, and questionnaires after them)."""
    block: int | None = None
    """1-based block number (trials and their questionnaires); ``None`` outside the blocks."""
    trial: int | None = None
    """1-based trial number within the block, or practice drive number."""
    rates_step: int | None = None
    """For a questionnaire after a drive: the index of the drive step it rates."""


def load_protocol(path: str | Path = DEFAULT_PROTOCOL_PATH, *, instruments_dir: Path | None = None) -> Protocol:
    """Load and validate a protocol file, and check that every instrument it
    names loads and fits its role. Raises ``ProtocolError``."""
    path = Path(path)
    protocol = load_validated(path, Protocol, ProtocolError, "protocol")
    _check_instruments(protocol, path, instruments_dir)
    return protocol


def _check_instruments(protocol: Protocol, path: Path, instruments_dir: Path | None) -> None:
    problems = []
    loaded = {}
    for iid in protocol.instrument_ids():
        try:
            loaded[iid] = load_instrument(iid, directory=instruments_dir)
        except InstrumentError as exc:
            problems.append(str(exc))
    for role, iid in (("trust.instrument", protocol.trust.instrument), ("style.instrument", protocol.style.instrument)):
        if iid in loaded and not loaded[iid].is_scored:
            problems.append(f"{role}: instrument {iid!r} is not scored, so it cannot give a normalised score")
    for page in protocol.sequence:
        if isinstance(page, ConsentPage) and page.instrument in loaded:
            items = loaded[page.instrument].items
            if not any(isinstance(i, CheckboxItem) and i.required for i in items):
                problems.append(f"sequence: consent instrument {page.instrument!r} has no required checkbox")
    drafts = [i for i, ins in loaded.items() if ins.is_draft]
    if drafts and (protocol.id, tuple(drafts)) not in _DRAFT_NOTICES_GIVEN:
        _DRAFT_NOTICES_GIVEN.add((protocol.id, tuple(drafts)))
        logger.info("protocol %s uses lab-draft instruments %s: review their wording", protocol.id, drafts)
    if problems:
        raise ProtocolError(f"invalid protocol {path}:\n  " + "\n  ".join(problems))


def _check_index(participant_index: int) -> None:
    if isinstance(participant_index, bool) or not isinstance(participant_index, int) or participant_index < 0:
        raise ProtocolError(f"participant_index must be an integer >= 0, got {participant_index!r}")


def condition_order(protocol: Protocol, participant_index: int) -> tuple[str, ...]:
    """Block order of conditions for the participant with this 0-based index in the study."""
    _check_index(participant_index)
    conds = tuple(protocol.blocks.conditions)
    if protocol.blocks.order.scheme == "ab_ba" and participant_index % 2 == 1:
        return conds[::-1]
    return conds


def expand_steps(protocol: Protocol, participant_index: int) -> list[Step]:
    """The participant's flat page sequence, numbered from 0."""
    order = condition_order(protocol, participant_index)
    steps: list[Step] = []
    seen: dict[str, int] = {}

    def add(kind: StepKind, key: str, **fields: object) -> int:
        # A page listed twice (say, the trust checklist before and after the blocks)
        # gets ':2', ':3' appended, so keys stay unique and stable.
        seen[key] = seen.get(key, 0) + 1
        if seen[key] > 1:
            key = f"{key}:{seen[key]}"
        steps.append(Step(index=len(steps), kind=kind, key=key, **fields))  # type: ignore[arg-type]
        return len(steps) - 1

    for page in protocol.sequence:
        if isinstance(page, ConsentPage):
            add("consent", "consent", instrument_id=page.instrument)
        elif isinstance(page, QuestionnairePage):
            add("questionnaire", f"questionnaire:{page.instrument}", instrument_id=page.instrument)
        elif isinstance(page, PracticePage):
            for n in range(1, page.drives + 1):
                at = add("practice", f"practice:{n}", condition=page.condition, trial=n)
                if page.questionnaire is not None:
                    add(
                        "questionnaire",
                        f"practice:{n}:{page.questionnaire}",
                        instrument_id=page.questionnaire,
                        condition=page.condition,
                        trial=n,
                        rates_step=at,
                    )
        elif isinstance(page, BlocksPage):
            q = protocol.blocks.questionnaire_after_trial
            for b, cond in enumerate(order, start=1):
                for t in range(1, protocol.blocks.trials_per_condition + 1):
                    at = add("trial", f"trial:b{b}:t{t}", condition=cond, block=b, trial=t)
                    add(
                        "questionnaire",
                        f"trial:b{b}:t{t}:{q}",
                        instrument_id=q,
                        condition=cond,
                        block=b,
                        trial=t,
                        rates_step=at,
                    )
        else:
            add("end", "end")
    return steps


def resume_step(steps: Sequence[Step], completed: Iterable[int]) -> Step | None:
    """The first step not completed, or ``None`` when every step is done."""
    done = set(completed)
    return next((s for s in steps if s.index not in done), None)


def step_after_interruption(protocol: Protocol, step: Step, attempts: int) -> int:
    """Index of the step to run after ``step`` (a trial or practice drive) was
    interrupted on its ``attempts``-th attempt (1-based)."""
    if step.kind not in ("trial", "practice"):
        raise ProtocolError(f"only a drive can be interrupted, got a {step.kind} step")
    if attempts < 1:
        raise ProtocolError(f"attempts must be >= 1, got {attempts}")
    spec = protocol.interrupted_trial
    if spec.policy == "repeat" and attempts < spec.max_attempts:
        return step.index
    return step.index + 1


def step_after_collision(protocol: Protocol, step: Step, attempts: int) -> int:
    """Index of the step to run after ``step`` (a trial or practice drive) ended in a collision on
    its ``attempts``-th attempt (1-based): the same step under ``repeat`` while attempts remain."""
    if step.kind not in ("trial", "practice"):
        raise ProtocolError(f"only a drive can end in a collision, got a {step.kind} step")
    if attempts < 1:
        raise ProtocolError(f"attempts must be >= 1, got {attempts}")
    spec = protocol.collided_trial
    if spec.policy == "repeat" and attempts < spec.max_attempts:
        return step.index
    return step.index + 1


def _check_unit(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ProtocolError(f"{name} must be a finite number in [0, 1], got {value!r}")
    if not 0.0 <= value <= 1.0:
        raise ProtocolError(f"{name} must lie in [0, 1], got {value!r}")
    return float(value)


def trust_group(protocol: Protocol, normalised_score: float) -> Literal["high", "low"]:
    """Trust group of a trial from its normalised trust score: ``high`` if >= the threshold."""
    s = _check_unit("normalised_score", normalised_score)
    return "high" if s >= protocol.trust.threshold_normalised else "low"


def _band(protocol: Protocol, normalised_score: float) -> int:
    s = _check_unit("normalised_score", normalised_score)
    return sum(1 for c in protocol.style.cut_points_normalised if s >= c)


def gamma_from_scale(protocol: Protocol, normalised_score: float) -> float:
    """Driving-style factor gamma (eq. 4) from the style scale's normalised score."""
    return protocol.style.gammas[_band(protocol, normalised_score)]


def style_from_scale(protocol: Protocol, normalised_score: float) -> str:
    """Style label (for example ``defensive``) from the style scale's normalised score."""
    return protocol.style.labels[_band(protocol, normalised_score)]


def tertile_cut_points(normalised_scores: Sequence[float]) -> tuple[float, float]:
    """Sample tertiles (the 1/3 and 2/3 quantiles, linear interpolation) of
    pilot scores, to paste into ``style.cut_points_normalised``. Raises
    ``ProtocolError`` when they would not be valid cut points (ties, 0 or 1)."""
    values = sorted(_check_unit("normalised_scores[i]", v) for v in normalised_scores)
    if len(values) < 3:
        raise ProtocolError(f"need at least 3 scores for tertiles, got {len(values)}")

    def quantile(q: float) -> float:
        pos = q * (len(values) - 1)
        lo = math.floor(pos)
        hi = min(lo + 1, len(values) - 1)
        return values[lo] + (pos - lo) * (values[hi] - values[lo])

    low, high = quantile(1 / 3), quantile(2 / 3)
    if not 0.0 < low < high < 1.0:
        raise ProtocolError(
            f"the scores are too tied or too extreme to split into tertiles (got {low:.3f}, {high:.3f}); "
            "choose cut points by hand"
        )
    return low, high

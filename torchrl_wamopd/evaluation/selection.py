"""A predeclared checkpoint-selection rule, as code.

Screening success on a handful of scenes cannot tell checkpoints apart (with a true
+12.5 pp, 3 scenes pick the better one 40 % of the time). The rule here is written
down before it is run and looks only at data disjoint from the held-out seeds:

1. **On-policy action disagreement first** (:func:`on_policy_disagreement`, lower
   is better): it is a continuous measurement over every visited context, far less
   noisy than success bits, and it is what OPD minimises.
2. **Ties are broken by screening success** on at least 10 scenes x 2 banks: a
   candidate ties with the best when its disagreement is within ``tolerance`` of the
   lowest (relative by default: ``d <= d_min * (1 + tolerance)``).
3. Remaining ties: lower disagreement, then the earlier candidate (e.g. fewer
   training steps).

:func:`select_checkpoint` returns the choice with the full ranking and a sentence
saying why, so a report can print the rule next to the result.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

from torchrl_wamopd.utils.checks import check_float, check_int

__all__ = ["Candidate", "SelectionRule", "choose_noise_scale", "select_checkpoint"]


@dataclass(frozen=True)
class SelectionRule:
    """The predeclared rule (frozen: a rule is declared, not tuned).

    Attributes:
        tolerance: width of the disagreement tie band.
        tolerance_mode: ``"relative"`` (``d <= d_min * (1 + tolerance)``) or
            ``"absolute"`` (``d <= d_min + tolerance``).
        min_scenes / min_banks: the screening that may break a tie must cover at least
            this many scene seeds and noise banks.

    Examples:
        >>> SelectionRule().describe().split(";")[0]
        'lowest on-policy action disagreement'
    """

    tolerance: float = 0.05
    tolerance_mode: str = "relative"
    min_scenes: int = 10
    min_banks: int = 2

    def __post_init__(self):
        if self.tolerance_mode not in ("relative", "absolute"):
            raise ValueError(
                f"tolerance_mode must be 'relative' or 'absolute', got {self.tolerance_mode!r}"
            )
        if not (self.tolerance >= 0 and math.isfinite(self.tolerance)):
            raise ValueError(f"tolerance must be finite and >= 0, got {self.tolerance}")
        if self.min_scenes < 1 or self.min_banks < 1:
            raise ValueError(
                f"min_scenes and min_banks must be >= 1, got {self.min_scenes}, {self.min_banks}"
            )

    def describe(self) -> str:
        """The rule in one sentence (for reports)."""
        band = (
            f"within {100 * self.tolerance:g}% of the lowest"
            if self.tolerance_mode == "relative"
            else f"within {self.tolerance:g} of the lowest"
        )
        return (
            f"lowest on-policy action disagreement; candidates {band} tie, and ties go to "
            f"the highest screening success on >= {self.min_scenes} scenes x "
            f">= {self.min_banks} banks, then the lower disagreement, then the earlier candidate"
        )

    def to_dict(self) -> dict[str, Any]:
        """The rule's settings and its sentence."""
        return {**asdict(self), "description": self.describe()}


@dataclass
class Candidate:
    """One checkpoint's selection metrics.

    Attributes:
        name: checkpoint name (e.g. ``"step_120"``).
        action_disagreement: on-policy action disagreement (lower is better).
        screening_successes: successes on the screening units (``None``: no screening).
        screening_scenes / screening_banks: what the screening covered.
        plan_disagreement: reported, not used by the rule.

    Raises:
        TypeError, ValueError: a metric that is not a finite number >= 0, a count that is
            not an int >= 0, or more screening successes than screening units.

    Examples:
        >>> Candidate("a", 0.1, 12, 10, 2).screening_rate
        0.6
    """

    name: str
    action_disagreement: float
    screening_successes: int | None = None
    screening_scenes: int = 0
    screening_banks: int = 0
    plan_disagreement: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise TypeError(f"Candidate.name must be a non-empty str, got {self.name!r}")
        n = f"Candidate {self.name!r}"
        self.action_disagreement = check_float(
            self.action_disagreement, f"{n}: action_disagreement", low=0.0
        )
        if self.plan_disagreement is not None:
            self.plan_disagreement = check_float(
                self.plan_disagreement, f"{n}: plan_disagreement", low=0.0
            )
        self.screening_scenes = check_int(self.screening_scenes, f"{n}: screening_scenes", low=0)
        self.screening_banks = check_int(self.screening_banks, f"{n}: screening_banks", low=0)
        if self.screening_successes is not None:
            self.screening_successes = check_int(
                self.screening_successes, f"{n}: screening_successes", low=0
            )
            if self.screening_successes > self.screening_units:
                raise ValueError(
                    f"{n}: screening_successes={self.screening_successes} is more than the "
                    f"screening units ({self.screening_scenes} screening_scenes x "
                    f"{self.screening_banks} screening_banks = {self.screening_units})"
                )

    @property
    def screening_units(self) -> int:
        """Scenes x banks."""
        return int(self.screening_scenes) * int(self.screening_banks)

    @property
    def screening_rate(self) -> float | None:
        """Screening success rate (``None`` without screening)."""
        if self.screening_successes is None or self.screening_units == 0:
            return None
        return self.screening_successes / self.screening_units

    @classmethod
    def from_results(
        cls,
        name: str,
        disagreement: Any,
        screening: Any | None = None,
        *,
        policy: str | None = None,
    ) -> Candidate:
        """From an :class:`OnPolicyDisagreement` and a screening ``PairedResult``.

        ``policy`` names the candidate's policy in the screening result (default:
        ``name``); the result must hold one task.
        """
        screened = {}
        if screening is not None:
            pol = name if policy is None else policy
            succ = screening.outcomes(pol, "success")
            screened = dict(
                screening_successes=sum(bool(s) for s in succ),
                screening_scenes=len({u["seed"] for u in screening.units}),
                screening_banks=len({str(u["bank"]) for u in screening.units}),
            )
            if screened["screening_scenes"] * screened["screening_banks"] != len(succ):
                raise ValueError(
                    f"screening of {name!r} is not a full scenes x banks grid "
                    f"({len(succ)} units, {screened['screening_scenes']} scenes, "
                    f"{screened['screening_banks']} banks)"
                )
        return cls(
            name,
            float(disagreement.action),
            plan_disagreement=float(disagreement.plan),
            **screened,
        )


def _as_candidate(c: Candidate | Mapping[str, Any], i: int) -> Candidate:
    if isinstance(c, Candidate):
        return c
    if isinstance(c, Mapping):
        try:
            return Candidate(**c)
        except TypeError as err:
            raise TypeError(f"candidate {i} ({dict(c)!r}) is not a Candidate: {err}") from err
    raise TypeError(f"candidate {i} must be a Candidate or a mapping, got {type(c).__name__}")


def select_checkpoint(
    candidates: Sequence[Candidate | Mapping[str, Any]],
    *,
    rule: SelectionRule | None = None,
) -> dict[str, Any]:
    """Apply the predeclared :class:`SelectionRule` to checkpoint candidates.

    Args:
        candidates: :class:`Candidate` s (or mappings of their fields), in a fixed
            order (the last tie-break prefers the earlier one).

    Keyword Args:
        rule: the rule (default :class:`SelectionRule`: 5 % relative band, screening
            on >= 10 scenes x 2 banks).

    Returns:
        ``{"selected", "rule", "tied", "decided_by", "reason", "ranking"}``: the chosen
        name, the rule, the candidates in the tie band, ``"disagreement"`` or
        ``"screening"``, one sentence, and every candidate's metrics in rank order.

    Raises:
        ValueError: no candidates, duplicate names, a non-finite disagreement, or a
            tie whose screening is missing or smaller than the rule requires.

    Examples:
        >>> pick = select_checkpoint([
        ...     {"name": "early", "action_disagreement": 0.30, "screening_successes": 14,
        ...      "screening_scenes": 10, "screening_banks": 2},
        ...     {"name": "late", "action_disagreement": 0.20, "screening_successes": 11,
        ...      "screening_scenes": 10, "screening_banks": 2}])
        >>> pick["selected"], pick["decided_by"]
        ('late', 'disagreement')
    """
    rule = SelectionRule() if rule is None else rule
    cands = [_as_candidate(c, i) for i, c in enumerate(candidates)]
    if not cands:
        raise ValueError("select_checkpoint needs at least one candidate")
    names = [c.name for c in cands]
    if len(set(names)) != len(names):
        raise ValueError(f"candidate names must be distinct, got {names}")
    for c in cands:
        if not math.isfinite(float(c.action_disagreement)) or c.action_disagreement < 0:
            raise ValueError(
                f"candidate {c.name!r}: action_disagreement must be finite and >= 0, "
                f"got {c.action_disagreement}"
            )
        if c.screening_successes is not None and (
            c.screening_scenes < rule.min_scenes or c.screening_banks < rule.min_banks
        ):
            raise ValueError(
                f"candidate {c.name!r}: screening covers {c.screening_scenes} scenes x "
                f"{c.screening_banks} banks; the rule needs >= {rule.min_scenes} x "
                f">= {rule.min_banks}"
            )
    best = min(c.action_disagreement for c in cands)
    limit = (
        best * (1 + rule.tolerance) if rule.tolerance_mode == "relative" else best + rule.tolerance
    )
    order = {c.name: i for i, c in enumerate(cands)}
    tied = [c for c in cands if c.action_disagreement <= limit]
    if len(tied) > 1:
        lacking = [c.name for c in tied if c.screening_rate is None]
        if lacking:
            raise ValueError(
                f"candidates {[c.name for c in tied]} tie on disagreement (<= {limit:.6g}); "
                f"breaking the tie needs screening success, which {lacking} lack"
            )

    def key(c: Candidate):
        in_band = c.action_disagreement <= limit
        rate = c.screening_rate if (in_band and len(tied) > 1) else 0.0
        return (not in_band, -(rate or 0.0), c.action_disagreement, order[c.name])

    ranked = sorted(cands, key=key)
    chosen = ranked[0]
    decided_by = "screening" if len(tied) > 1 else "disagreement"
    if decided_by == "disagreement":
        reason = (
            f"{chosen.name!r} has the lowest on-policy action disagreement "
            f"({chosen.action_disagreement:.6g}); no other candidate is within the tie band"
        )
    else:
        reason = (
            f"{len(tied)} candidates tie on disagreement (<= {limit:.6g}); {chosen.name!r} has "
            f"the highest screening success among them ({chosen.screening_successes}/"
            f"{chosen.screening_units})"
        )
    return {
        "selected": chosen.name,
        "rule": rule.to_dict(),
        "tied": [c.name for c in tied],
        "decided_by": decided_by,
        "reason": reason,
        "ranking": [
            {**asdict(c), "screening_rate": c.screening_rate, "in_tie_band": c in tied}
            for c in ranked
        ],
    }


def choose_noise_scale(successes: Mapping[float, int]) -> float:
    """A deployment temperature chosen on screening units: the most successes wins.

    ``successes`` maps each noise scale a policy was evaluated at (on screening units,
    never held-out ones) to its success count there. A tie goes to the larger scale, the
    one nearer to the sampler the model was trained with.

    Raises:
        TypeError: ``successes`` is not a mapping, or a count is not an int.
        ValueError: no scale, a negative or non-finite scale, or a negative count.

    Examples:
        >>> choose_noise_scale({1.0: 94, 0.8: 116, 0.6: 125, 0.4: 138})
        0.4
        >>> choose_noise_scale({1.0: 107, 0.8: 106, 0.6: 92})
        1.0
        >>> choose_noise_scale({1.0: 90, 0.6: 95, 0.4: 95})
        0.6
    """
    if not isinstance(successes, Mapping):
        raise TypeError(
            f"choose_noise_scale: successes must map noise scale -> count, got {successes!r}"
        )
    if not successes:
        raise ValueError("choose_noise_scale: no scale to choose from")
    for scale, count in successes.items():
        check_float(scale, "choose_noise_scale: a noise scale (key of successes)", low=0.0)
        check_int(count, f"choose_noise_scale: successes[{scale!r}]", low=0)
    return float(max(successes, key=lambda sc: (successes[sc], sc)))

"""The release rule as code: the teacher gate, deployment temperatures, the student budget.

A released pair is only as useful as the claims its card can back. The rule has three
parts, each decided on its own screening units (never on held-out scenes):

1. **Teacher gate** (:func:`teacher_gate`): the teacher succeeds on at least half of its
   screening scenes, its video plan predicts the next frame better than copying the
   latest one (plan / copy MSE <= 0.5), and its actions read the plan (RMS plan
   reliance :func:`rms_plan_reliance` >= 2).
2. **Deployment temperature** (:func:`screen_temperatures`,
   :func:`deployment_temperatures`): for the teacher and the student separately, the
   noise scale in :data:`NOISE_SCALES` with the most screening successes (a tie goes
   to the larger scale). The card records it and every consumer uses it by default.
3. **Student budget** (:func:`choose_student_budget`): one consistency-distillation
   budget for every task of a generation: the largest of :data:`STUDENT_BUDGETS` at
   which the most tasks show a teacher - student gap of at least 20 pp, both at their
   own temperatures.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from torchrl_wamopd.evaluation.selection import choose_noise_scale

__all__ = [
    "NOISE_SCALES",
    "STUDENT_BUDGETS",
    "TeacherGate",
    "choose_release_temperatures",
    "choose_student_budget",
    "deployment_temperatures",
    "paired_screening",
    "rms_plan_reliance",
    "screen_temperatures",
    "teacher_gate",
]

#: Noise scales a deployment temperature is chosen from (0: the deterministic solve).
NOISE_SCALES: tuple[float, ...] = (1.0, 0.8, 0.6, 0.4, 0.2, 0.0)

#: Consistency-distillation budgets (optimiser steps) the student budget is chosen from.
STUDENT_BUDGETS: tuple[int, ...] = (200, 100, 50, 25)


def rms_plan_reliance(reliance: Mapping[str, Any]) -> float:
    """Plan reliance as an RMS ratio, from :func:`~torchrl_wamopd.evaluation.plan_reliance`.

    How far the action chunk moves when its own plan is replaced by another context's
    (same action noise), divided by how far it moves between two action-noise draws
    with its own plan: ``sqrt(other_plan_ratio)``. 0 for a decoder that ignores its
    plan. (``plan_reliance``'s ``reliance`` field adds a noise change to the numerator
    and is not this number.)

    Raises:
        KeyError: ``reliance`` has no ``"other_plan_ratio"``.

    Examples:
        >>> rms_plan_reliance({"other_plan_ratio": 7.29})
        2.7
    """
    if "other_plan_ratio" not in reliance:
        raise KeyError(f"rms_plan_reliance needs 'other_plan_ratio', got {sorted(reliance)}")
    return round(math.sqrt(max(float(reliance["other_plan_ratio"]), 0.0)), 4)


@dataclass(frozen=True)
class TeacherGate:
    """Thresholds of the teacher gate (see :func:`teacher_gate`).

    Args:
        min_success: least screening success rate.
        max_plan_copy: largest plan / copy-latest-frame MSE ratio.
        min_plan_reliance: least RMS plan reliance (:func:`rms_plan_reliance`).

    Examples:
        >>> TeacherGate().min_plan_reliance
        2.0
    """

    min_success: float = 0.5
    max_plan_copy: float = 0.5
    min_plan_reliance: float = 2.0


def teacher_gate(
    success_rate: float, plan_diagnostics: Mapping[str, Any], *, gate: TeacherGate = TeacherGate()
) -> dict[str, Any]:
    """Whether a teacher may be released: success, plan quality and plan reliance.

    Args:
        success_rate: the teacher's success rate on its screening units (0..1).
        plan_diagnostics: :func:`~torchrl_wamopd.evaluation.plan_quality`'s output on
            the same roll-outs (``"ratio"`` and ``"reliance"``).

    Keyword Args:
        gate: the thresholds.

    Returns:
        ``{"passed", "checks": {name: {"value", "threshold", "passed"}}, "gate"}``.

    Raises:
        KeyError: the diagnostics lack ``"ratio"`` or ``"reliance"``.

    Examples:
        >>> diag = {"ratio": 0.12, "reliance": {"other_plan_ratio": 7.4}}
        >>> teacher_gate(1.0, diag)["passed"]
        True
        >>> out = teacher_gate(1.0, {"ratio": 0.09, "reliance": {"other_plan_ratio": 2.38}})
        >>> out["passed"], out["checks"]["plan_reliance"]["value"]
        (False, 1.5427)
    """
    for key in ("ratio", "reliance"):
        if key not in plan_diagnostics:
            raise KeyError(f"teacher_gate: plan_diagnostics has no {key!r} entry")
    values = {
        "success": (float(success_rate), gate.min_success, float(success_rate) >= gate.min_success),
        "plan_copy": (
            float(plan_diagnostics["ratio"]),
            gate.max_plan_copy,
            float(plan_diagnostics["ratio"]) <= gate.max_plan_copy,
        ),
    }
    rel = rms_plan_reliance(plan_diagnostics["reliance"])
    values["plan_reliance"] = (rel, gate.min_plan_reliance, rel >= gate.min_plan_reliance)
    checks = {k: {"value": v, "threshold": t, "passed": bool(p)} for k, (v, t, p) in values.items()}
    return {
        "passed": all(c["passed"] for c in checks.values()),
        "checks": checks,
        "gate": asdict(gate),
    }


def _scale_name(name: str, scale: float) -> str:
    return f"{name}@{float(scale):g}"


def paired_screening(
    policies: Mapping[str, Any],
    env_fn: Callable[[], Any],
    *,
    seeds: Sequence[int],
    banks: Sequence[int],
    task: str,
    max_macro_steps: int | None = None,
    out_path: str | Path | None = None,
    progress: bool = True,
    on_step: Callable[..., Any] | None = None,
    cache_dir: str | Path | None = None,
    env_key: str = "default",
):
    """One exactly paired screening evaluation (a ``PairedResult``) of ``policies``.

    The release's screening and temperature choices all run through it, so every choice
    sees the same units the same way. With ``cache_dir`` every policy's per-unit outcomes
    are kept in an :class:`~torchrl_wamopd.evaluation.cache.OutcomeCache` (keyed by its
    weights and temperature, the unit, and ``env_key``): a model already screened there,
    under any name, does not run again.
    """
    from torchrl_wamopd.evaluation import PairedSpec, paired_evaluate
    from torchrl_wamopd.evaluation.cache import OutcomeCache

    if cache_dir is not None and on_step is not None:
        raise ValueError("paired_screening: on_step needs cache_dir=None (cached units do not run)")
    cache = None if cache_dir is None else OutcomeCache(cache_dir, env_key=env_key)
    spec = PairedSpec(env_fn, seeds=list(seeds), noise_banks=list(banks), task=task,
                      max_macro_steps=max_macro_steps, progress_bar=progress, cache=cache)  # fmt: skip
    cached = list(policies) if cache is not None else ()
    return paired_evaluate(dict(policies), spec, out_path=out_path, cached=cached, on_step=on_step)


def screen_temperatures(
    models: Mapping[str, Any],
    env_fn: Callable[[], Any],
    *,
    seeds: Sequence[int],
    banks: Sequence[int],
    task: str,
    scales: Sequence[float] = NOISE_SCALES,
    max_macro_steps: int | None = None,
    out_path: str | Path | None = None,
    progress: bool = True,
    cache_dir: str | Path | None = None,
    env_key: str = "default",
) -> dict[str, dict[float, int]]:
    """Success counts of every model at every noise scale, on exactly paired units.

    Every ``(model, scale)`` runs as its own policy ``"name@scale"`` in one
    :func:`~torchrl_wamopd.evaluation.paired_evaluate` call, so all of them see the
    same scenes and the same locked noise (scaled by their temperature).

    Args:
        models: ``name -> WorldActionModel``.
        env_fn: a zero-argument factory of the WAM env.

    Keyword Args:
        seeds: screening scene seeds.
        banks: noise banks.
        task: the ManiSkill task (names the noise bank).
        scales: the noise scales to try.
        max_macro_steps: the episode cap.
        out_path: the per-unit JSON (finished units of a matching file are reused).
        progress: show a progress bar.
        cache_dir, env_key: reuse outcomes across calls (see :func:`paired_screening`).

    Returns:
        ``{name: {scale: successes}}`` over ``len(seeds) * len(banks)`` units.

    Raises:
        ValueError: no model, no scale, or a negative scale.
    """
    from torchrl_wamopd.modules import WAMPolicy

    scales = [float(s) for s in scales]
    if not models or not scales:
        raise ValueError("screen_temperatures needs at least one model and one scale")
    if any(s < 0 for s in scales):
        raise ValueError(f"screen_temperatures: noise scales must be >= 0, got {scales}")
    policies = {
        _scale_name(name, s): WAMPolicy(m, noise_scale=s)
        for name, m in models.items()
        for s in scales
    }
    result = paired_screening(policies, env_fn, seeds=seeds, banks=banks, task=task,
                              max_macro_steps=max_macro_steps, out_path=out_path,
                              progress=progress, cache_dir=cache_dir, env_key=env_key)  # fmt: skip
    counts: dict[str, dict[float, int]] = {}
    for name in models:
        counts[name] = {
            s: sum(bool(u["outcomes"][_scale_name(name, s)]["success"]) for u in result.units)
            for s in scales
        }
    return counts


def deployment_temperatures(counts: Mapping[str, Mapping[float, int]]) -> dict[str, float]:
    """Each model's deployment temperature: the most successes, a tie to the larger scale.

    Examples:
        >>> deployment_temperatures({"teacher": {1.0: 9, 0.4: 9}, "student": {1.0: 5, 0.4: 8}})
        {'teacher': 1.0, 'student': 0.4}
    """
    return {name: choose_noise_scale(by_scale) for name, by_scale in counts.items()}


def choose_student_budget(
    gaps_pp: Mapping[str, Mapping[int, float]],
    *,
    budgets: Sequence[int] = STUDENT_BUDGETS,
    min_gap_pp: float = 20.0,
) -> int:
    """One student budget for a generation: the most tasks with a gap >= ``min_gap_pp``.

    Args:
        gaps_pp: ``task -> {budget: teacher - student screening gap in pp}``, both at
            their own deployment temperatures; only tasks whose teacher passed the
            gate belong here.

    Keyword Args:
        budgets: the candidate budgets (optimiser steps).
        min_gap_pp: the gap a task must show to count.

    Returns:
        The budget with the most tasks counted; a tie goes to the larger budget.

    Raises:
        ValueError: no task or no budget, or a task lacks a candidate budget.

    Examples:
        >>> choose_student_budget({"A": {200: 10, 100: 25, 50: 30, 25: 40},
        ...                        "B": {200: 0, 100: 5, 50: 20, 25: 35}})
        50
        >>> choose_student_budget({"A": {200: 0, 100: 0, 50: 0, 25: 0}})
        200
    """
    budgets = [int(b) for b in budgets]
    if not gaps_pp or not budgets:
        raise ValueError("choose_student_budget needs at least one task and one budget")
    for task, by_budget in gaps_pp.items():
        missing = [b for b in budgets if b not in {int(k) for k in by_budget}]
        if missing:
            raise ValueError(
                f"choose_student_budget: task {task!r} has no gap for budgets {missing}"
            )

    def tasks_with_gap(b: int) -> int:
        return sum(
            float({int(k): v for k, v in g.items()}[b]) >= min_gap_pp for g in gaps_pp.values()
        )

    return max(budgets, key=lambda b: (tasks_with_gap(b), b))


def choose_release_temperatures(
    config: Any,
    models: Mapping[str, Any],
    env_fn: Callable[[], Any],
    *,
    out_path: str | Path | None = None,
    fresh: bool = True,
    progress: bool = True,
    cache_dir: str | Path | None = None,
    env_key: str = "default",
) -> dict:
    """The card's ``"deployment"`` entry: each model's temperature, chosen on its units.

    Every model runs at every ``config.temperature.noise_scales`` on ``config.temperature.temperature_seeds`` x
    ``config.temperature.temperature_banks`` (:func:`~torchrl_wamopd.trainers.release_rule.screen_temperatures`);
    each gets the scale with the most successes, a tie to the larger scale. With no
    scales every model keeps scale 1.

    Args:
        config: the release's config.
        models: ``{"teacher": ..., "student": ...}``.
        env_fn: a zero-argument factory of the release's WAM env.

    Keyword Args:
        out_path: the per-unit JSON; ``fresh`` deletes a stale one first.
        fresh: the models or the units changed since ``out_path`` was written.
        progress: show a progress bar.
        cache_dir, env_key: reuse outcomes of models screened before (same weights).

    Returns:
        ``{"<name>_noise_scale": s, ..., "successes": {name: {scale: n}}, "units",
        "seeds", "banks", "scales"}``.
    """
    out = {f"{name}_noise_scale": 1.0 for name in models}
    units = len(config.temperature.temperature_seeds) * len(config.temperature.temperature_banks)
    out.update(seeds=list(config.temperature.temperature_seeds), banks=list(config.temperature.temperature_banks),
               scales=list(config.temperature.noise_scales), units=units, successes={})  # fmt: skip
    if not config.temperature.noise_scales:
        return out
    if fresh and out_path is not None and Path(out_path).exists():
        Path(out_path).unlink()
    counts = screen_temperatures(models, env_fn, seeds=config.temperature.temperature_seeds,
                                 banks=config.temperature.temperature_banks, task=config.task,
                                 scales=config.temperature.noise_scales,
                                 max_macro_steps=config.screening.max_macro_steps, out_path=out_path,
                                 progress=progress, cache_dir=cache_dir,
                                 env_key=env_key)  # fmt: skip
    for name, scale in deployment_temperatures(counts).items():
        out[f"{name}_noise_scale"] = scale
    out["successes"] = {name: {f"{s:g}": n for s, n in c.items()} for name, c in counts.items()}
    return out

"""End-to-end workflows behind the ``wamopd`` command: OPD from a release, evaluation, quickstart.

Seed splits (kept disjoint on purpose): demonstrations use scene seeds from 0, OPD
collection draws from the env's seeded generator, screening uses 900000+ and the
held-out evaluation 1000000+.
"""

from __future__ import annotations

import copy
import time
from dataclasses import replace
from functools import partial
from pathlib import Path

import torch

from torchrl_wamopd.evaluation import (
    PairedSpec,
    PlanStripRecorder,
    paired_evaluate,
    write_report,
)
from torchrl_wamopd.evaluation.cache import OutcomeCache
from torchrl_wamopd.models import FrameAutoencoder, WAMConfig
from torchrl_wamopd.modules import (
    LockedNoiseBank,
    WAMPolicy,
    WorldActionModel,
    adapter_file_hparams,
    apply_joint_lora,
    load_lora_adapters,
)
from torchrl_wamopd.releases import Release, release_horizon
from torchrl_wamopd.trainers import DemoContextSource, OPDConfig, OPDTrainer
from torchrl_wamopd.trainers.opd_sections import OPDLoRAConfig
from torchrl_wamopd.transforms import TeacherLabeler, make_wam_env
from torchrl_wamopd.utils.checks import check_int
from torchrl_wamopd.utils.io import atomic_write_json
from torchrl_wamopd.workflow_config import mode_overrides

__all__ = [
    "CACHED_POLICIES",
    "EVAL_SEED_BASE",
    "cached_policies",
    "gap_recovery",
    "load_adapted",
    "opd_from_release",
    "opd_trajectories",
    "quickstart",
    "release_horizon",
    "save_plan_strips",
    "wam_spec",
]

EVAL_SEED_BASE = 1_000_000


def _load(task: str, release_path: str | Path | None) -> Release:
    """The release at ``release_path``, else the packaged release of ``task``."""
    return Release.load(task, path=release_path)


def opd_from_release(
    config: OPDConfig,
    *,
    out_dir: str | Path,
    release_path: str | Path | None = None,
    resume: bool = False,
    progress: bool = True,
    screen: bool = True,
) -> tuple[WorldActionModel, dict]:
    """Run OPD on a released (student, teacher) pair; returns the adapted student + selection.

    The returned student carries the *selected* checkpoint's adapters. A config whose
    ``act_noise_scale`` is ``None`` collects at the release card's student temperature
    (:meth:`~torchrl_wamopd.releases.Release.noise_scale`); ``context_source="demos"``
    takes its contexts from fresh demonstrations of the release's task
    (:meth:`~torchrl_wamopd.trainers.DemoContextSource.from_release`).
    """
    rel = _load(config.task, release_path)
    config = config.resolved(rel.noise_scale("student"))
    if config.screening.screening_macro_steps is None:  # screen on whole episodes of the release
        config = replace(
            config, screening=replace(config.screening, screening_macro_steps=rel.horizon)
        )
    cap = max(config.macro_steps_per_trajectory, config.screening_episode_steps)
    # config.task, not the card's: the trainer keys its noise banks by it as well
    env_fn = rel.env_fn(task=config.task, max_macro_steps=cap)
    trainer = OPDTrainer(
        rel.student,
        rel.teacher,
        env_fn,
        config=config,
        out_dir=out_dir,
        resume=resume,
        progress=progress,
        screen=screen,
        demo_source=DemoContextSource.from_release(rel, task=config.task)
        if config.collect.context_source == "demos"
        else None,
    )
    summary = trainer.train()
    selected = Path(out_dir) / "selected" / "adapters.safetensors"
    if selected.exists():
        load_lora_adapters(trainer.student, selected)
    return trainer.student, summary


def disagreement_before_after(selection: dict) -> dict | None:
    """Screening on-policy disagreement of the released (before) and selected (after) student.

    ``selection`` is what :meth:`OPDTrainer.train` returns; ``None`` without screening.

    Examples:
        >>> disagreement_before_after({"before": {"action_disagreement": 0.02,
        ...     "plan_disagreement": 0.5}, "selected": {"action_disagreement": 0.01,
        ...     "plan_disagreement": 0.4, "iteration": 3}})["action_ratio"]
        0.5
    """
    before, after = selection.get("before"), selection.get("selected")
    if not before or not after or before.get("action_disagreement") is None:
        return None
    out = {"iteration": after["iteration"]}
    for k in ("action", "plan"):
        b, a = before[f"{k}_disagreement"], after[f"{k}_disagreement"]
        out |= {f"{k}_before": b, f"{k}_after": a, f"{k}_ratio": a / b if b else None}
    return out


def gap_recovery(teacher: float, student: float, opd: float) -> float | None:
    """``(OPD - student) / (teacher - student)``; ``None`` when there is no gap.

    Examples:
        >>> gap_recovery(0.75, 0.25, 0.5)
        0.5
        >>> gap_recovery(0.5, 0.5, 0.6) is None
        True
    """
    gap = teacher - student
    return None if gap <= 0 else round((opd - student) / gap, 6)


#: The policies of ``wamopd eval`` whose outcomes an outcome cache keeps: they do not
#: change between evaluations of adapted students.
CACHED_POLICIES = ("teacher", "released")


def cached_policies(policies, spec: PairedSpec) -> tuple[str, ...]:
    """The :data:`CACHED_POLICIES` among ``policies`` when ``spec`` has a cache, else none.

    Examples:
        >>> spec = PairedSpec(lambda: None, task="T", seeds=[0], noise_banks=[0])
        >>> cached_policies({"teacher": 0, "opd": 1}, spec)
        ()
    """
    return () if spec.cache is None else tuple(n for n in CACHED_POLICIES if n in policies)


def wam_spec(
    task: str,
    codec: FrameAutoencoder,
    config: WAMConfig,
    *,
    seeds,
    banks=(0, 1),
    max_macro_steps: int = 20,
    workers: int = 1,
    cache_dir: str | Path | None = None,
    progress: bool = True,
    randomize=None,
) -> PairedSpec:
    """The :class:`~torchrl_wamopd.evaluation.PairedSpec` of World Action Models in ``make_wam_env``.

    The env of ``wamopd eval``: ``make_wam_env(task, codec=codec, config=config,
    max_macro_steps=max_macro_steps)``, locked noise banks ``banks``.

    Args:
        task: the ManiSkill task.
        codec: the release's frame codec.
        config: the models' :class:`~torchrl_wamopd.models.WAMConfig`.

    Keyword Args:
        seeds: scene seeds.
        banks: noise bank ids.
        max_macro_steps: the episode length in macro-steps.
        workers: ``> 1`` shards the units over that many worker processes
            (``backend="process"``; the per-unit outcomes are those of one process).
        cache_dir: an :class:`~torchrl_wamopd.evaluation.cache.OutcomeCache` folder
            (keyed by the codec's weights) for the outcomes of unchanging policies
            (pass ``cached=cached_policies(policies, spec)`` to :func:`paired_evaluate`).
        progress: show a progress bar.
        randomize: a :class:`~torchrl_wamopd.envs.randomize.RandomizeSpec` that
            randomises every scene (``PairedSpec.randomize``); ``None``: the task's own.

    Examples:
        >>> from torchrl_wamopd.models import WAMConfig
        >>> spec = wam_spec("PushCube-v1", FrameAutoencoder(hidden=4), WAMConfig(),
        ...                 seeds=[1000000, 1000001], workers=2)
        >>> spec.backend, spec.num_workers, spec.noise_banks, spec.max_macro_steps
        ('process', 2, (0, 1), 20)
        >>> wam_spec("PushCube-v1", None, WAMConfig(), seeds=[0], workers=0)
        Traceback (most recent call last):
        ...
        ValueError: workers must be >= 1, got 0
    """
    workers = check_int(workers, "workers", low=1)
    cache = None if cache_dir is None else OutcomeCache.for_codec(cache_dir, codec)
    env_fn = partial(
        make_wam_env, task, codec=codec, config=config, max_macro_steps=max_macro_steps
    )
    return PairedSpec(
        env_fn,
        seeds=list(seeds),
        noise_banks=list(banks),
        task=task,
        max_macro_steps=max_macro_steps,
        backend="process" if workers > 1 else "serial",
        num_workers=workers,
        cache=cache,
        progress_bar=progress,
        randomize=randomize,
    )


def save_plan_strips(
    policy: WAMPolicy | WorldActionModel,
    name: str,
    spec: PairedSpec,
    *,
    codec: FrameAutoencoder,
    out_dir: str | Path,
    teacher: WorldActionModel | None = None,
    units: int = 2,
) -> list[Path]:
    """Plan strips of ``policy`` on the first ``units`` units of ``spec``, in ``out_dir/plan_strips``.

    A short serial roll-out of ``policy`` alone, which is its roll-out in the paired
    evaluation of ``spec`` (a unit's outcome depends only on the unit). Each strip shows
    the decoded plan next to the ``teacher``'s plan for the same history (when given)
    and the real next frame.

    Returns:
        The strip images, ``plan_strip_{task}_seed{seed}_bank{bank}.png``.
    """
    labeler = (
        TeacherLabeler(teacher, noise_bank=LockedNoiseBank(spec.task, "plan-strip"))
        if teacher is not None
        else None
    )

    def teacher_plan(td):
        ctx = td.select(*teacher.in_keys).clone()
        return labeler.label(ctx).get(("teacher", "video_plan"))

    def decode(z):
        return codec.decode(z.reshape(-1, *codec.config.latent_shape))

    recorder = PlanStripRecorder(
        name,
        decode=decode,
        teacher_plan=teacher_plan if teacher is not None else None,
        max_units=units,
    )
    n_seeds = max(1, -(-int(units) // len(spec.noise_banks)))  # ceil: enough for units
    scale = {k: v for k, v in (spec.noise_scales or {}).items() if k == name}
    short = replace(spec, seeds=spec.seeds[:n_seeds], backend="serial", num_workers=1,
                    noise_scales=scale or None, cache=None, progress_bar=False,
                    bootstrap_resamples=1)  # fmt: skip
    with torch.no_grad():
        paired_evaluate({name: policy}, short, on_step=recorder)
    return recorder.save(Path(out_dir) / "plan_strips")


def opd_trajectories(horizon: int, *, contexts: int | None = None) -> dict:
    """OPD trajectories (and contexts) of whole episodes of ``horizon`` macro-steps.

    The paper's package is 8 trajectories x 20 macro-steps = 160 contexts. For another
    horizon it becomes ``round(160 / horizon)`` whole trajectories; a given
    ``contexts`` becomes the fewest whole trajectories that hold it (rounded up), so
    no trajectory is cut before the task's horizon: one cut at 53 of DrawSVG-v1's 62
    macro-steps would never show OPD the end of the drawing.

    Examples:
        >>> opd_trajectories(20), opd_trajectories(32), opd_trajectories(62)
        ({'num_trajectories': 8, 'contexts': 160}, {'num_trajectories': 5, 'contexts': 160}, {'num_trajectories': 3, 'contexts': 186})
        >>> opd_trajectories(20, contexts=480), opd_trajectories(62, contexts=160)
        ({'num_trajectories': 24, 'contexts': 480}, {'num_trajectories': 3, 'contexts': 186})
    """
    horizon = int(horizon)
    if contexts is not None:
        n = max(1, -(-int(contexts) // horizon))  # ceil
        return {"num_trajectories": n, "contexts": n * horizon}
    n = max(1, round(OPDConfig().contexts / horizon))
    return {"num_trajectories": n, "contexts": n * horizon}


def quickstart(
    task: str = "PushCube-v1",
    *,
    out_dir: str | Path = "outputs/quickstart",
    num_seeds: int = 10,
    banks=(0, 1),
    modes=("fixed_package",),
    release_path: str | Path | None = None,
    opd_overrides: dict | None = None,
    max_macro_steps: int | None = None,
    progress: bool = True,
    workers: int = 1,
) -> dict:
    """Load the released pair, run OPD, evaluate exactly paired, write a report.

    ``opd_overrides`` are :class:`OPDConfig` fields (the CLI passes
    :meth:`~torchrl_wamopd.workflow_config.QuickstartConfig.opd_overrides`: its recipe,
    by default :data:`~torchrl_wamopd.trainers.config.DEFAULT_RECIPE`, under its ``opd``
    section); with one mode the adapted model is called ``"opd"``, with both
    ``"opd"`` and ``"opd_iterative"``. An iterative mode of overrides that set no
    ``rounds`` (a fixed-package recipe, such as the default) takes
    :data:`~torchrl_wamopd.workflow_config.ITERATIVE_ARM`.

    ``max_macro_steps`` (``None``: the release's horizon, :func:`release_horizon`) is the
    evaluation episode length; OPD trajectories have the same length, so when it is
    not 20 the paper's 8 x 20 = 160 contexts become ``round(160 / max_macro_steps)``
    whole trajectories (DrawSVG-v1's 62 macro-steps: 3 trajectories, 186 contexts),
    unless ``opd_overrides`` sets ``num_trajectories`` (see :func:`opd_trajectories`
    for a given ``contexts``).

    ``workers > 1`` runs the paired evaluation in that many worker processes (see
    :func:`wam_spec`).

    Returns a summary with per-policy success, paired statistics and gap recovery.
    """
    t0 = time.time()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rel = _load(task, release_path)
    teacher, codec, card = rel.teacher, rel.codec, rel.card
    if max_macro_steps is None:
        max_macro_steps = rel.horizon
    overrides = dict(opd_overrides or {})
    overrides.setdefault("screening_macro_steps", max_macro_steps)
    if "num_trajectories" not in overrides:
        overrides.update(opd_trajectories(max_macro_steps, contexts=overrides.get("contexts")))
    # every policy at its deployment temperature: the card's for the pair, OPD's own
    models: dict[str, WAMPolicy] = {"teacher": rel.policy("teacher"), "released": rel.policy()}
    opd_summaries = {}
    for mode in modes:
        fields = mode_overrides(overrides, mode)
        cfg = OPDConfig.from_dict({**fields, "task": task, "mode": mode})
        name = "opd" if len(modes) == 1 or mode == "fixed_package" else "opd_iterative"
        adapted, summary = opd_from_release(
            cfg, out_dir=out / name, release_path=release_path, progress=progress
        )
        scale = cfg.resolved(rel.noise_scale("student")).collect.act_noise_scale
        models[name] = WAMPolicy(adapted, noise_scale=scale)
        opd_summaries[name] = summary
    seeds = list(range(EVAL_SEED_BASE, EVAL_SEED_BASE + num_seeds))
    spec = wam_spec(task, codec, models["teacher"].model.config, seeds=seeds, banks=banks,
                    max_macro_steps=max_macro_steps, workers=workers, progress=progress)  # fmt: skip
    with torch.no_grad():
        result = paired_evaluate(models, spec, reference="released",
                                 out_path=out / "report" / "paired.json")  # fmt: skip
    write_report(result, out / "report")
    plan_policy = "opd" if "opd" in models else next(iter(models))
    save_plan_strips(models[plan_policy], plan_policy, spec, codec=codec, teacher=teacher,
                     out_dir=out / "report")  # fmt: skip
    rates = {name: result.success_rate(name) for name in models}
    summary = {
        "task": task,
        "units": len(seeds) * len(banks),
        "success": rates,
        "compare": {name: result.compare(name) for name in models if name != "released"},
        "gap_recovery": {
            name: gap_recovery(rates["teacher"], rates["released"], rates[name])
            for name in models
            if name.startswith("opd")
        },
        "disagreement": {
            name: disagreement_before_after(sel) for name, sel in opd_summaries.items()
        },
        "opd": opd_summaries,
        "noise_scales": {name: policy.noise_scale for name, policy in models.items()},
        "release_card": card.get("screening"),
        "wall_s": round(time.time() - t0, 1),
    }
    atomic_write_json(out / "summary.json", summary, default=str)
    return summary


def load_adapted(
    task: str,
    adapters: str | Path,
    *,
    release_path: str | Path | None = None,
    rank: int | None = None,
    alpha: float | None = None,
) -> WorldActionModel:
    """A released student with OPD adapters loaded from ``adapters`` (safetensors).

    Args:
        task: the released task.
        adapters: an adapter file written by ``save_lora_adapters`` (every OPD run's
            ``selected/adapters.safetensors``).
        release_path: a release folder instead of the packaged one.
        rank, alpha: the adapters' LoRA rank and alpha; by default the ones the file
            records (for a file that records none, ``OPDConfig``'s defaults: the
            paper's 8 and 16). Given ones must match the file's.

    Raises:
        FileNotFoundError: no file at ``adapters``.
        ValueError: a given ``rank`` / ``alpha`` differs from the file's, or the file's
            adapters do not fit the student (the key and the file are named).
    """
    recorded = adapter_file_hparams(adapters) or {
        "rank": OPDLoRAConfig.lora_rank,
        "alpha": OPDLoRAConfig.lora_alpha,
    }
    student = copy.deepcopy(_load(task, release_path).student)
    apply_joint_lora(
        student,
        rank=recorded["rank"] if rank is None else rank,
        alpha=recorded["alpha"] if alpha is None else alpha,
    )
    return load_lora_adapters(student, adapters)

"""The release pipeline: demos -> frame codec -> teacher -> one-step student -> model card.

This mirrors how the paper's starting point came about (LingBot-VA teacher, Flash-WAM
student distilled from it) at a scale a 2-core CPU can run:

1. motion-planner demonstrations (or a ManiSkill trajectory file's episodes,
   ``demos.demo_file``) replayed through ``ManiSkillEnv`` (rgb, macro-steps of ``H``
   relative joint targets),
2. a frozen conv frame codec fitted on the demo frames,
3. the teacher: a flow-matching WAM (:class:`~torchrl_wamopd.objectives.WAMFlowMatchingLoss`)
   on history contexts built from the demos, with +-``pixel_shift`` px random-shift
   augmentation precomputed in latent space,
4. the released student: a copy of the teacher switched to the one-step consistency
   parameterisation and distilled with :class:`~torchrl_wamopd.objectives.WAMConsistencyLoss`
   for a fixed, documented budget (``student_steps``),
5. screening evaluation of both and a model card (JSON + Markdown).

The pieces live in one module each: :mod:`~torchrl_wamopd.trainers.release_config`
(:class:`ReleaseConfig`), :mod:`~torchrl_wamopd.trainers.release_data` (demos and
augmented contexts), :mod:`~torchrl_wamopd.trainers.release_card` (the model card)
and :mod:`torchrl_wamopd.releases` (loading a release: :class:`~torchrl_wamopd.releases.Release`).
This module trains the models and runs the stages in order (:func:`release`); it
re-exports the names it used to define.
"""

from __future__ import annotations

import copy
import functools
import json
import math
import shlex
import sys
import time
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.objectives import SoftUpdate

from torchrl_wamopd.evaluation.plan_quality import (
    PlanRecorder,
    plan_quality,
    recorded_diagnostics,
)
from torchrl_wamopd.evaluation.runner import policy_fingerprint
from torchrl_wamopd.models import FrameAutoencoder, WAMConfig, fit_frame_autoencoder
from torchrl_wamopd.modules import WAMPolicy, WorldActionModel
from torchrl_wamopd.objectives import WAMConsistencyLoss, WAMFlowMatchingLoss
from torchrl_wamopd.releases import RELEASED_ROOT, load_released, released_dir  # noqa: F401
from torchrl_wamopd.trainers.config_tree import flat_view
from torchrl_wamopd.trainers.loop_checkpoint import LoopCheckpoint
from torchrl_wamopd.trainers.release_card import (  # noqa: F401
    CARD_SCHEMA,
    card_markdown,
    model_card,
    plan_diagnostic_lines,
)
from torchrl_wamopd.trainers.release_config import ReleaseConfig
from torchrl_wamopd.trainers.release_data import augmented_contexts, demo_contexts, load_demo_data
from torchrl_wamopd.trainers.release_multitask import finish_multitask_release, load_multitask_demos
from torchrl_wamopd.trainers.release_rule import (
    choose_release_temperatures,
    paired_screening,
    teacher_gate,
)
from torchrl_wamopd.transforms.wam_env import make_wam_env
from torchrl_wamopd.utils.io import atomic_write_json, atomic_write_text, read_json

__all__ = [
    "ReleaseConfig",
    "augmented_contexts",
    "demo_contexts",
    "distill_student",
    "fit_teacher",
    "load_demo_data",
    "load_released",
    "release",
    "released_dir",
    "screen_models",
    "train_codec",
    "train_student",
    "train_teacher",
]


# ---------------------------------------------------------------------- training
def _stats(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    flat = x.reshape(-1, x.shape[-1]).float()
    return flat.mean(0), flat.std(0)


def _train_loop(loss_fn, params, data: TensorDictBase, *, steps, batch_size, lr, seed, desc,
                progress, after_step=None, proprio_noise=None,
                proprio_dropout=None, sample_weight=None, checkpoint=None) -> list[float]:  # fmt: skip
    """AdamW + cosine decay over random minibatches of ``data``; returns per-step losses.

    ``proprio_noise``: a ``[P]`` std; each minibatch's ``"proprio"`` gets fresh
    Gaussian noise of that std. ``proprio_dropout``: ``(p, [P] fill)``; each
    context's proprio is replaced by ``fill`` with probability ``p``.
    ``sample_weight``: ``[N]`` relative probabilities of drawing each entry of
    ``data`` (``None``: uniform). All draw from the loop's seeded generator.
    ``checkpoint``: a :class:`LoopCheckpoint`; the loop resumes from it and saves to it,
    so a killed run ends with the weights of an uninterrupted one.
    """
    from tqdm.auto import tqdm

    opt = torch.optim.AdamW(params, lr=lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda i: 0.5 * (1 + math.cos(math.pi * min(i, steps) / max(steps, 1)))
    )
    gen = torch.Generator().manual_seed(seed)
    losses: list[float] = []
    start = 0
    loss_gen = getattr(loss_fn, "generator", None)
    if checkpoint is not None:
        start, losses = checkpoint.restore(loss_fn, opt, sched, gen, loss_gen)
    bar = tqdm(range(start, steps), desc=desc, disable=not progress, initial=start, total=steps)
    for step in bar:
        if sample_weight is None:
            idx = torch.randint(0, data.shape[0], (batch_size,), generator=gen)
        else:
            idx = torch.multinomial(sample_weight, batch_size, replacement=True, generator=gen)
        batch = data[idx]
        if proprio_noise is not None:
            proprio = batch["proprio"]
            noise = torch.randn(proprio.shape, generator=gen, dtype=proprio.dtype)
            batch.set("proprio", proprio + noise * proprio_noise)
        if proprio_dropout is not None:
            prob, fill = proprio_dropout
            drop = torch.rand(batch.shape[0], 1, generator=gen) < prob
            batch.set(
                "proprio", torch.where(drop, fill.to(batch["proprio"].dtype), batch["proprio"])
            )
        out = loss_fn(batch)
        total = sum(v for k, v in out.items() if k.startswith("loss_"))
        opt.zero_grad(set_to_none=True)
        total.backward()
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        opt.step()
        sched.step()
        if after_step is not None:
            after_step()
        losses.append(float(total.detach()))
        if len(losses) % 50 == 0:
            bar.set_postfix(loss=sum(losses[-50:]) / 50)
        if checkpoint is not None:
            checkpoint.maybe_save(step + 1, loss_fn, opt, sched, gen, losses=losses,
                                  loss_generator=loss_gen)  # fmt: skip
    return losses


def fit_teacher(
    contexts: TensorDictBase,
    model_config: WAMConfig,
    *,
    steps: int,
    batch_size: int = 64,
    lr: float = 3e-4,
    video_steps: int = 10,
    action_steps: int = 10,
    seed: int = 0,
    proprio_noise: float = 0.0,
    proprio_dropout: float = 0.0,
    first_chunk_weight: float = 1.0,
    plan_mix: float = 0.0,
    action_proprio_dropout: float = 0.0,
    progress: bool = True,
    checkpoint: LoopCheckpoint | None = None,
) -> tuple[WorldActionModel, list[float]]:
    """Train a teacher WAM by flow matching (teacher forcing) on demo contexts.

    ``proprio_noise`` > 0 adds fresh Gaussian noise of that many (per-dimension)
    standard deviations to every minibatch's proprio; ``proprio_dropout`` > 0
    replaces a context's proprio by the data mean with that probability;
    ``first_chunk_weight`` != 1 draws contexts at ``"macro_step"`` 0 that many times
    as often as the others; ``plan_mix`` and ``action_proprio_dropout`` are
    :class:`WAMFlowMatchingLoss`'s. A residual
    ``model_config`` gets its ``plan_delta_std`` from the contexts. ``checkpoint``
    (a :class:`LoopCheckpoint`) makes the training resumable, bit for bit.

    Returns the teacher (``sampler="euler"``) and its per-step loss curve.
    """
    torch.manual_seed(seed)
    teacher = WorldActionModel(
        model_config, sampler="euler", video_steps=video_steps, action_steps=action_steps
    )
    mean, std = _stats(contexts["target", "action_chunk"])
    pmean, pstd = _stats(contexts["proprio"])
    delta_std = None
    if model_config.plan_residual:
        delta = contexts["target", "video_plan"] - contexts["history", "latents"][:, -1:]
        delta_std = delta.transpose(0, 2).reshape(delta.shape[2], -1).std(1)
    teacher.set_normalization(
        action_mean=mean, action_std=std, proprio_mean=pmean, proprio_std=pstd,
        plan_delta_std=delta_std,
    )  # fmt: skip
    loss = WAMFlowMatchingLoss(
        teacher, plan_mix=plan_mix, action_proprio_dropout=action_proprio_dropout,
        generator=torch.Generator().manual_seed(seed + 1),
    )  # fmt: skip
    params = [p for p in teacher.parameters() if p.requires_grad]
    noise = pstd * proprio_noise if proprio_noise > 0 else None
    weight = None
    if first_chunk_weight != 1.0:
        if "macro_step" not in contexts.keys():
            raise KeyError("first_chunk_weight needs a 'macro_step' entry in the contexts")
        first = contexts["macro_step"].reshape(-1) == 0
        weight = torch.where(first, float(first_chunk_weight), 1.0)
    curve = _train_loop(loss, params, contexts, steps=steps, batch_size=batch_size, lr=lr,
                        seed=seed + 2, desc="teacher (flow matching)", progress=progress,
                        proprio_noise=noise,
                        proprio_dropout=(proprio_dropout, pmean) if proprio_dropout > 0 else None,
                        sample_weight=weight, checkpoint=checkpoint)  # fmt: skip
    teacher.eval()
    for p in teacher.parameters():
        p.requires_grad_(False)
    return teacher, curve


def distill_student(
    teacher: WorldActionModel,
    contexts: TensorDictBase,
    *,
    steps: int,
    batch_size: int = 32,
    lr: float = 1e-4,
    seed: int = 0,
    progress: bool = True,
) -> tuple[WorldActionModel, list[float]]:
    """Flash-WAM-style one-step student: teacher weights, consistency sampler, distilled.

    ``steps`` is the fixed distillation budget (0 gives the un-distilled one-step map).
    """
    student = WorldActionModel(
        copy.deepcopy(teacher.network), sampler="consistency", video_steps=1, action_steps=1
    )
    student.load_state_dict(teacher.state_dict())
    for p in student.parameters():
        p.requires_grad_(True)
    student.train()
    curve: list[float] = []
    if steps > 0:
        loss = WAMConsistencyLoss(
            student, teacher, generator=torch.Generator().manual_seed(seed + 1)
        )
        params = [p for p in loss.parameters() if p.requires_grad]
        updater = SoftUpdate(loss, eps=0.95).step
        curve = _train_loop(loss, params, contexts, steps=steps, batch_size=batch_size, lr=lr,
                            seed=seed + 2, desc="student (consistency)", progress=progress,
                            after_step=updater)  # fmt: skip
    student.eval()
    for p in student.parameters():
        p.requires_grad_(False)
    return student, curve


def _wam_env_fn(task: str, codec: FrameAutoencoder, config: WAMConfig, max_macro_steps: int):
    """Zero-argument factory of the env the models are screened in (``make_wam_env``)."""
    return functools.partial(
        make_wam_env, task, codec=codec, config=config, max_macro_steps=max_macro_steps
    )


def screen_models(
    models: dict[str, WorldActionModel],
    codec: FrameAutoencoder,
    task: str,
    *,
    seeds,
    banks,
    max_macro_steps: int,
    out_path: str | Path | None = None,
    progress: bool = True,
    on_step=None,
):
    """Exact-paired screening of several WAMs on ``task`` (returns a ``PairedResult``)."""
    cfg = next(iter(models.values())).config
    return paired_screening({name: WAMPolicy(m) for name, m in models.items()},
                            _wam_env_fn(task, codec, cfg, max_macro_steps), seeds=seeds,
                            banks=banks, task=task, max_macro_steps=max_macro_steps,
                            out_path=out_path, progress=progress, on_step=on_step)  # fmt: skip


# ---------------------------------------------------------------------- stages
def train_codec(config: ReleaseConfig, demos: TensorDictBase, *, progress: bool = True):
    """Fit and freeze the frame codec on the demo frames; returns ``(codec, mse curve)``."""
    torch.manual_seed(config.seed)
    codec = FrameAutoencoder(config.codec_config())
    frames = torch.cat([demos["pixels"], demos["next", "pixels"][-1:]], 0)
    curve = fit_frame_autoencoder(codec, frames, epochs=config.codec.codec_epochs, batch_size=64,
                                  foreground_weight=config.codec.codec_foreground_weight,
                                  generator=torch.Generator().manual_seed(config.seed),
                                  progress=progress)  # fmt: skip
    return codec.freeze(), curve


def train_teacher(config: ReleaseConfig, contexts: TensorDictBase, *, progress: bool = True,
                  checkpoint: LoopCheckpoint | None = None):  # fmt: skip
    """The release's teacher on ``contexts``; returns ``(teacher, loss curve)``.

    ``checkpoint``: resume from / save to it (see :class:`LoopCheckpoint`).
    """
    mcfg = config.model_config(action_dim=contexts["target", "action_chunk"].shape[-1],
                               proprio_dim=contexts["proprio"].shape[-1],
                               task_cond_dim=contexts["task_cond"].shape[-1])  # fmt: skip
    return fit_teacher(contexts, mcfg, steps=config.teacher.teacher_steps, batch_size=config.teacher.teacher_batch_size,
                       lr=config.teacher.teacher_lr, video_steps=config.teacher.teacher_video_steps,
                       action_steps=config.teacher.teacher_action_steps, seed=config.seed,
                       proprio_noise=config.teacher.proprio_noise,
                       proprio_dropout=config.teacher.proprio_dropout,
                       first_chunk_weight=config.teacher.first_chunk_weight,
                       plan_mix=config.teacher.plan_mix,
                       action_proprio_dropout=config.teacher.action_proprio_dropout,
                       progress=progress, checkpoint=checkpoint)  # fmt: skip


def train_student(config: ReleaseConfig, teacher: WorldActionModel, contexts: TensorDictBase, *,
                  progress: bool = True):  # fmt: skip
    """The released student distilled from ``teacher``; returns ``(student, loss curve)``."""
    return distill_student(teacher, contexts, steps=config.student.student_steps,
                           batch_size=config.student.student_batch_size, lr=config.student.student_lr,
                           seed=config.seed, progress=progress)  # fmt: skip


_STAGES = ("codec", "teacher", "student")
_STAGE_FIELDS = {
    "codec": ("task", "tasks", "num_demos", "demo_seed", "demo_max_steps", "demo_file", "action_chunk", "image_size", "camera_fov", "latent_channels",
              "latent_size", "codec_hidden", "codec_epochs", "codec_foreground_weight", "seed"),
    "teacher": ("history", "num_blocks", "width", "num_heads", "patch_size", "history_actions",
                "plan_residual", "shift_mode", "plan_mix", "action_proprio_dropout", "pixel_shift", "proprio_noise", "proprio_dropout", "first_chunk_weight", "augment_copies", "teacher_steps", "teacher_batch_size",
                "teacher_lr", "teacher_video_steps", "teacher_action_steps"),
    "student": ("student_steps", "student_batch_size", "student_lr"),
}  # fmt: skip
"""Config fields each release stage depends on (a rerun retrains from the first changed)."""
_NEWER_FIELDS = ("demo_file", "tasks")
"""Stage fields added after teacher loop checkpoints were keyed (left out of the key while ``None``)."""


_TEMPERATURE_FIELDS = ("temperature_seeds", "temperature_banks", "noise_scales", "max_macro_steps")


def release(
    config: ReleaseConfig,
    *,
    out_dir: str | Path,
    demos_dir: str | Path | None = None,
    progress: bool = True,
    command: str | None = None,
    checkpoint_every: int = 1000,
) -> dict:
    """Run the whole release of one task (or of ``config.tasks``) and return its model card.

    Writes ``codec/``, ``teacher/``, ``student/``, ``card.json`` and ``card.md`` into
    ``out_dir`` (demos and screening results under ``out_dir/work`` unless
    ``demos_dir`` names demonstrations generated with the same settings). The
    teacher's training saves its whole state every ``checkpoint_every`` steps; a
    release killed part-way and run again continues from there to the same weights.
    A multi-task config (``config.tasks``) reads one demo folder per task under
    ``demos_dir`` and is judged per task (:mod:`~torchrl_wamopd.trainers.release_multitask`).
    """
    cfg = config
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cfg_path = out_dir / "release_config.json"
    # An interrupted release continues: stages whose checkpoints exist are loaded, not
    # retrained -- but only for the very same config.
    previous = flat_view(read_json(cfg_path)) if cfg_path.exists() else None
    resume = previous is not None
    now = cfg.flat_dict()  # stages compare leaves, so a file of either layout is read
    atomic_write_json(cfg_path, cfg.to_dict())
    curves_path = out_dir / "work" / "curves.json"
    curves = read_json(curves_path) if resume and curves_path.exists() else {}
    timings = read_json(out_dir / "work" / "timings.json") if resume and (
        out_dir / "work" / "timings.json").exists() else {}  # fmt: skip
    reused: set[str] = set()

    def done(name: str, weights: str) -> bool:
        # a stage is reused when it and every earlier stage ran with the same fields
        fields_ = [f for st in _STAGES[: _STAGES.index(name) + 1] for f in _STAGE_FIELDS[st]]
        same = previous is not None and all(previous.get(f) == now[f] for f in fields_)
        if same and (out_dir / name / weights).exists():
            reused.add(name)
            return True
        curves.pop(name, None)
        timings.pop(f"{name}_s", None)
        return False

    def record(stage: str, t_start: float, curve=None) -> None:
        timings[f"{stage}_s"] = round(time.time() - t_start, 1)
        if curve is not None:
            curves[stage] = curve
        (out_dir / "work").mkdir(parents=True, exist_ok=True)
        atomic_write_json(curves_path, curves)
        atomic_write_json(out_dir / "work" / "timings.json", timings)

    t0 = time.time()
    if cfg.tasks is None:
        demos, meta = load_demo_data(
            cfg, demos_dir or out_dir / "work" / "demos", progress=progress
        )
    else:  # one demo folder per task under demos_dir (see release_multitask)
        demos, meta = load_multitask_demos(cfg, demos_dir or out_dir / "work" / "demos",
                                           progress=progress)  # fmt: skip
    timings.setdefault("demos_s", round(time.time() - t0, 1))
    t = time.time()
    if done("codec", "codec.safetensors"):
        codec = FrameAutoencoder.from_pretrained(out_dir / "codec")
    else:
        codec, codec_curve = train_codec(cfg, demos, progress=progress)
        codec.save_pretrained(out_dir / "codec")
        record("codec", t, codec_curve)
    t = time.time()
    contexts = demo_contexts(cfg, demos, codec)
    if done("teacher", "model.safetensors"):
        teacher = WorldActionModel.from_pretrained(out_dir / "teacher")
    else:
        # a killed teacher training resumes from its last checkpoint, bit for bit
        # (a field newer than the key leaves it while unset: earlier runs' keys still match)
        key = json.dumps({f: now[f] for st in _STAGES[:2] for f in _STAGE_FIELDS[st]
                          if not (f in _NEWER_FIELDS and now[f] is None)})  # fmt: skip
        ckpt = LoopCheckpoint(out_dir / "work" / "teacher_loop.pt", every=checkpoint_every, key=key)
        teacher, teacher_curve = train_teacher(cfg, contexts, progress=progress, checkpoint=ckpt)
        teacher.save_pretrained(out_dir / "teacher")
        ckpt.remove()
        record("teacher", t, teacher_curve)
    t = time.time()
    if done("student", "model.safetensors"):
        student = WorldActionModel.from_pretrained(out_dir / "student")
    else:
        student, student_curve = train_student(cfg, teacher, contexts, progress=progress)
        student.save_pretrained(out_dir / "student")
        record("student", t, student_curve)
    same_temps = reused == set(_STAGES) and previous is not None and all(
        previous.get(f) == now[f] for f in _TEMPERATURE_FIELDS)  # fmt: skip
    if cfg.tasks is not None:
        return finish_multitask_release(
            cfg, out_dir=out_dir, teacher=teacher, student=student, codec=codec, demos=demos,
            contexts=contexts, meta=meta, curves=curves, timings=timings,
            fresh_temperatures=not same_temps, progress=progress,
            command=command or " ".join(shlex.quote(a) for a in sys.argv))  # fmt: skip
    t = time.time()
    screen_path = out_dir / "work" / "screening.json"
    screen_fields = ("screening_seeds", "screening_banks", "max_macro_steps")
    same_screen = previous is not None and all(previous.get(f) == now[f] for f in screen_fields)
    if screen_path.exists() and not (reused == set(_STAGES) and same_screen):
        screen_path.unlink()  # other models or seeds: screen afresh
    models = {"teacher": teacher, "student": student}
    recorders = {name: PlanRecorder(name, context_keys=m.in_keys) for name, m in models.items()}

    def record_plans(**step):
        recorders[step["policy"]](**step)

    result = screen_models(models, codec, cfg.task,
                           seeds=cfg.screening.screening_seeds, banks=cfg.screening.screening_banks,
                           max_macro_steps=cfg.screening.max_macro_steps,
                           out_path=screen_path, progress=progress,
                           on_step=record_plans)  # fmt: skip
    timings["screening_s"] = round(time.time() - t, 1)
    plan_diag = {}
    for name, m in models.items():
        if recorders[name].plans:
            plan_diag[name] = recorded_diagnostics(m, recorders[name], codec)
        else:  # screening reused from disk: roll out once more for the plans
            plan_diag[name] = plan_quality(
                m, codec, _wam_env_fn(cfg.task, codec, m.config, cfg.screening.max_macro_steps),
                seeds=cfg.screening.screening_seeds, banks=cfg.screening.screening_banks,
                max_macro_steps=cfg.screening.max_macro_steps, task=cfg.task)  # fmt: skip
    from torchrl_wamopd.evaluation.reliance import input_reliance

    plain = contexts[: contexts.shape[0] // max(cfg.teacher.augment_copies, 1)]  # un-augmented copy
    reliance = {name: input_reliance(m, plain, seed=cfg.seed)
                for name, m in (("teacher", teacher), ("student", student))}  # fmt: skip
    t = time.time()
    deployment = choose_release_temperatures(
        cfg, {"teacher": teacher, "student": student},
        _wam_env_fn(cfg.task, codec, teacher.config, cfg.screening.max_macro_steps),
        out_path=out_dir / "work" / "temperatures.json",
        cache_dir=out_dir / "work" / "outcome_cache",
        env_key=policy_fingerprint(codec),
        fresh=not same_temps,
        progress=progress,
    )  # fmt: skip
    timings["temperature_s"] = round(time.time() - t, 1)
    timings["total_s"] = round(sum(v for k, v in timings.items() if k != "total_s"), 1)
    card = model_card(cfg, command=command or " ".join(shlex.quote(a) for a in sys.argv),
                      teacher=teacher, student=student, codec=codec, demos=demos,
                      contexts=contexts, demo_metadata=meta, curves=curves, screening=result,
                      input_reliance=reliance, plan_diagnostics=plan_diag,
                      wall_time_s=timings)  # fmt: skip
    card["deployment"] = deployment
    card["teacher_gate"] = teacher_gate(result.success_rate("teacher"), plan_diag["teacher"])
    atomic_write_text(out_dir / "card.md", card_markdown(card))
    atomic_write_json(out_dir / "card.json", card)  # last: a card.json means a whole release
    return card

"""The sections of :class:`~torchrl_wamopd.trainers.OPDConfig` (each checks its own fields).

Examples:
    >>> OPDOptimConfig().lr, OPDLossConfig().flow_coeff, OPDLabelConfig().label_mode
    (2e-05, 0.2, 'coherent')
    >>> OPDScreeningConfig(screening_banks=(0, 0))
    Traceback (most recent call last):
    ...
    ValueError: OPDScreeningConfig.screening_banks has repeats: (0, 0)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from torchrl_wamopd.objectives._common import PENALTIES
from torchrl_wamopd.utils.checks import (
    SCREENING_SEEDS,
    check_bool,
    check_choice,
    check_float,
    check_int,
    check_seeds,
    screening_seeds,
)

__all__ = [
    "CONTEXT_SOURCES",
    "OPDCollectConfig",
    "OPDLabelConfig",
    "OPDLoRAConfig",
    "OPDLossConfig",
    "OPDOptimConfig",
    "OPDRunConfig",
    "OPDScreeningConfig",
]

_BETA = ("none", "constant", "linear", "exponential")
_LABEL_MODES = ("coherent", "exact_condition")
_LOGGERS = ("csv", "tensorboard", "wandb")
#: Where :class:`OPDCollectConfig` ``context_source`` takes the labelled contexts from.
CONTEXT_SOURCES = ("student", "teacher", "demos")


def _as_sequence(value, name: str) -> tuple:
    if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple, range)):
        raise TypeError(f"{name} must be a list of ints, got {value!r}")
    return tuple(value)


@dataclass
class OPDOptimConfig:
    """The optimiser of the adapters (AdamW).

    Attributes:
        batch_size: contexts per optimiser step.
        lr: AdamW learning rate.
        weight_decay: AdamW weight decay.
        grad_clip: gradient-norm clip (``None``: off).
        ema_decay: Polyak averaging of the adapters (``0``: off). With ``d > 0`` the
            policy (the student that collects, is screened, checkpointed and selected)
            is an exponential moving average of the optimised adapters with decay
            ``min(d, (1 + n) / (10 + n))`` after step ``n``
            (:class:`~torchrl_wamopd.trainers.opd_ema.AdapterEMA`); the optimiser goes
            on from the raw adapters. No extra env step.
    """

    batch_size: int = 4
    lr: float = 2e-5
    weight_decay: float = 0.0
    grad_clip: float | None = 1.0
    ema_decay: float = 0.0

    def __post_init__(self):
        n = type(self).__name__
        self.batch_size = check_int(self.batch_size, f"{n}.batch_size", low=1)
        self.lr = check_float(self.lr, f"{n}.lr", low=0.0, low_open=True)
        self.weight_decay = check_float(self.weight_decay, f"{n}.weight_decay", low=0.0)
        if self.grad_clip is not None:
            self.grad_clip = check_float(self.grad_clip, f"{n}.grad_clip", low=0.0, low_open=True)
        self.ema_decay = check_float(self.ema_decay, f"{n}.ema_decay", low=0.0, high=1.0)
        if self.ema_decay >= 1.0:
            raise ValueError(f"{n}.ema_decay must be < 1 (1 would never move), got 1.0")


@dataclass
class OPDLoRAConfig:
    """JointLoRA on every shared-block Linear.

    Attributes:
        lora_rank: adapter rank.
        lora_alpha: adapter alpha (the update is scaled by ``alpha / rank``).
    """

    lora_rank: int = 8
    lora_alpha: float = 16.0

    def __post_init__(self):
        n = type(self).__name__
        self.lora_rank = check_int(self.lora_rank, f"{n}.lora_rank", low=1)
        self.lora_alpha = check_float(self.lora_alpha, f"{n}.lora_alpha", low=0.0, low_open=True)


@dataclass
class OPDLossConfig:
    """The OPD loss (:class:`~torchrl_wamopd.objectives.OPDLoss`).

    Attributes:
        video_coeff: weight of the video (plan) term.
        action_coeff: weight of the action term.
        flow_coeff: weight of the flow-matching term.
        delta: the penalty's scale.
        penalty: ``"pseudo_huber"``, ``"huber"`` or ``"l2"``.
        action_only: train on the action term only.
    """

    video_coeff: float = 1.0
    action_coeff: float = 1.0
    flow_coeff: float = 0.2
    delta: float = 1.0
    penalty: Literal["pseudo_huber", "huber", "l2"] = "pseudo_huber"
    action_only: bool = False

    def __post_init__(self):
        n = type(self).__name__
        for name in ("video_coeff", "action_coeff", "flow_coeff"):
            setattr(self, name, check_float(getattr(self, name), f"{n}.{name}", low=0.0))
        self.delta = check_float(self.delta, f"{n}.delta", low=0.0, low_open=True)
        check_choice(self.penalty, f"{n}.penalty", PENALTIES)
        check_bool(self.action_only, f"{n}.action_only")


@dataclass
class OPDLabelConfig:
    """How the teacher labels the collected contexts.

    Attributes:
        label_mode: ``"coherent"`` (paper) or ``"exact_condition"``.
        label_batch_size: contexts per teacher call.
        label_noise: ``"independent"`` (the teacher labels with its own locked noise)
            or ``"shared"`` (the teacher's solve starts from the noise the student
            consumed; see :class:`~torchrl_wamopd.transforms.TeacherLabeler`).
        label_draws: noise draws labelled per collected context (needs
            ``label_noise="shared"``). ``1``: the consumed noise only. ``K > 1`` adds
            ``K - 1`` copies of every collected context with fresh student noise (video,
            action and flow-matching), the student's plan and chunk re-solved from it
            and the teacher's label solved from the same noise, so the student learns
            its noise-to-chunk map at ``K`` points per history for no extra env step.
            The buffer holds ``K`` times the contexts; an epoch is ``K`` times longer.
        label_noise_scale: the teacher's temperature when it labels: its label solves
            start from this multiple of their noise (``1``: the trained sampler; ``0``:
            its deterministic solve; :class:`~torchrl_wamopd.transforms.TeacherLabeler`'s
            ``noise_scale``). The teacher that acts (DAgger mixing) and the
            disagreement yardstick keep scale 1.
        label_workers: Ray actors that label, each with a teacher replica (0: the
            trainer's process labels). Labels are bit-identical to the local labeller's;
            needs the ``ray`` extra (:class:`~torchrl_wamopd.transforms.TeacherLabelerPool`).
    """

    label_mode: Literal["coherent", "exact_condition"] = "coherent"
    label_batch_size: int = 32
    label_noise: Literal["independent", "shared"] = "independent"
    label_draws: int = 1
    label_noise_scale: float = 1.0
    label_workers: int = 0

    def __post_init__(self):
        n = type(self).__name__
        check_choice(self.label_mode, f"{n}.label_mode", _LABEL_MODES)
        self.label_batch_size = check_int(self.label_batch_size, f"{n}.label_batch_size", low=1)
        check_choice(self.label_noise, f"{n}.label_noise", ("independent", "shared"))
        self.label_draws = check_int(self.label_draws, f"{n}.label_draws", low=1)
        if self.label_draws > 1 and self.label_noise != "shared":
            raise ValueError(
                f"{n}.label_draws = {self.label_draws} > 1 needs label_noise='shared' (the "
                f"extra draws are labelled from their own noise), got {self.label_noise!r}"
            )
        self.label_noise_scale = check_float(
            self.label_noise_scale, f"{n}.label_noise_scale", low=0.0
        )
        self.label_workers = check_int(self.label_workers, f"{n}.label_workers", low=0)


@dataclass
class OPDCollectConfig:
    """Where the contexts come from: the acting policy, DAgger mixing, aggregation.

    Attributes:
        aggregate: iterative mode keeps every round's contexts (``False``: the last
            round's only).
        beta_schedule: DAgger mixing probability per round (:func:`beta_at`):
            ``"none"``, ``"constant"``, ``"linear"`` or ``"exponential"``.
        beta0: the first round's mixing probability.
        beta_decay: the exponential schedule's decay.
        act_noise_scale: the student's temperature when it acts: it collects (and is
            screened for success, and re-solves ``label_draws`` copies) from this
            multiple of its noise, and the scaled noise is what is stored and trained on,
            so OPD is on-policy for a student deployed at
            ``WAMPolicy(noise_scale=act_noise_scale)``. ``1``: the trained sampler;
            ``None``: the release card's student deployment temperature
            (:meth:`~torchrl_wamopd.releases.Release.noise_scale`), filled in by
            :meth:`~torchrl_wamopd.trainers.OPDConfig.resolved` where the release is
            loaded. The disagreement yardstick keeps scale 1, and shared-noise labels
            start from the noise the student consumed (the scaled one).
        context_source: where the labelled contexts come from. ``"student"`` (OPD):
            the student's own closed-loop roll-outs (DAgger-mixed in iterative mode).
            ``"teacher"`` (off-policy distillation): the teacher's closed-loop
            roll-outs, the teacher executing every chunk at scale 1 (the beta fields
            are unused). ``"demos"`` (off-policy distillation): macro-steps of fresh
            motion-planner demonstrations on fresh scenes (``DemoContextSource``).
            Everything else (adapters, optimiser, teacher labels,
            label count, selection) is OPD's; the env steps of every source are the
            control steps the simulator ran to produce the contexts.
        collector_backend: ``"local"`` (a TorchRL ``Collector`` in this process) or ``"ray"``
            (TorchRL's ``RayCollector``: one Ray actor collects with the current student
            weights; needs ``pip install -e ".[ray]"``; same contexts as ``"local"``).
    """

    aggregate: bool = True
    beta_schedule: Literal["none", "constant", "linear", "exponential"] = "none"
    beta0: float = 0.5
    beta_decay: float = 0.5
    act_noise_scale: float | None = 1.0
    context_source: Literal["student", "teacher", "demos"] = "student"
    collector_backend: Literal["local", "ray"] = "local"

    def __post_init__(self):
        n = type(self).__name__
        check_bool(self.aggregate, f"{n}.aggregate")
        check_choice(self.beta_schedule, f"{n}.beta_schedule", _BETA)
        self.beta0 = check_float(self.beta0, f"{n}.beta0", low=0.0, high=1.0)
        self.beta_decay = check_float(self.beta_decay, f"{n}.beta_decay", low=0.0, high=1.0)
        if self.act_noise_scale is not None:
            self.act_noise_scale = check_float(
                self.act_noise_scale, f"{n}.act_noise_scale", low=0.0
            )
        check_choice(self.context_source, f"{n}.context_source", CONTEXT_SOURCES)
        check_choice(self.collector_backend, f"{n}.collector_backend", ("local", "ray"))


@dataclass
class OPDScreeningConfig:
    """The screening split and the predeclared checkpoint rule.

    Attributes:
        screening_seeds: scenes of the screening split (disjoint from evaluation
            seeds) the student is rolled out on after every iteration.
        screening_banks: noise banks of the screening split (default 10 scenes x 2 banks).
        screening_macro_steps: episode length of the screening roll-outs (``None``:
            the trajectory length, ``contexts // num_trajectories``).
            :func:`~torchrl_wamopd.workflows.opd_from_release` sets ``None`` to the
            release's horizon, so a task whose episodes outlast one collection
            trajectory is screened on whole episodes.
        selection: the predeclared checkpoint rule. ``"disagreement"``
            (:func:`~torchrl_wamopd.evaluation.select_checkpoint`): lowest on-policy
            action disagreement with the teacher on the screening roll-outs, ties
            (within 5 %) broken by screening success; ``"screening"``: the paper's
            order (success, then progress, then calibration loss). Without
            screening seeds the rule has no data and the last iteration is selected.
        selection_includes_start: the released student (its screening before the
            first update) is a candidate of the rule too, so a run whose every update
            measures worse keeps it (``False``: trained iterations only).
        disagreement_draws: teacher draws ``K`` per screening context whose mean the
            student's executed chunk is compared with.
        disagreement_noise: ``"independent"`` (the teacher's ``K`` draws use its own
            noise) or ``"shared"`` (one draw, solved from the very noise the student
            consumed; ``disagreement_draws`` is then unused). Shared is the yardstick
            where the teacher's own draws differ more than the student does from their
            mean (a plan-reading teacher; ``OnPolicyDisagreement.teacher_level``).
        calibration_trajectories: disjoint student trajectories whose labelled OPD loss
            is the third selection criterion (0 disables it).
    """

    screening_seeds: tuple[int, ...] = field(default_factory=screening_seeds)
    screening_banks: tuple[int, ...] = (0, 1)
    screening_macro_steps: int | None = None
    selection: Literal["disagreement", "screening"] = "disagreement"
    selection_includes_start: bool = True
    disagreement_draws: int = 2
    disagreement_noise: Literal["independent", "shared"] = "independent"
    calibration_trajectories: int = 2

    def __post_init__(self):
        n = type(self).__name__
        self.screening_seeds = check_seeds(
            self.screening_seeds, f"{n}.screening_seeds", split=SCREENING_SEEDS
        )
        self.screening_banks = tuple(
            check_int(b, f"{n}.screening_banks[{i}]", low=0)
            for i, b in enumerate(_as_sequence(self.screening_banks, f"{n}.screening_banks"))
        )
        if len(set(self.screening_banks)) != len(self.screening_banks):
            raise ValueError(f"{n}.screening_banks has repeats: {self.screening_banks}")
        if self.screening_macro_steps is not None:
            self.screening_macro_steps = check_int(
                self.screening_macro_steps, f"{n}.screening_macro_steps", low=1
            )
        if self.screening_seeds and not self.screening_banks:
            raise ValueError(f"{n}.screening_banks is empty but screening_seeds is not")
        check_choice(self.selection, f"{n}.selection", ("disagreement", "screening"))
        self.selection_includes_start = check_bool(
            self.selection_includes_start, f"{n}.selection_includes_start"
        )
        self.disagreement_draws = check_int(
            self.disagreement_draws, f"{n}.disagreement_draws", low=1
        )
        check_choice(self.disagreement_noise, f"{n}.disagreement_noise", ("independent", "shared"))
        self.calibration_trajectories = check_int(
            self.calibration_trajectories, f"{n}.calibration_trajectories", low=0
        )


@dataclass
class OPDRunConfig:
    """Logging of an OPD run.

    Attributes:
        logger: ``"csv"``, ``"tensorboard"`` or ``"wandb"``.
        grad_interaction_every: log the video/action gradient cosine every N steps.
    """

    logger: Literal["csv", "tensorboard", "wandb"] = "csv"
    grad_interaction_every: int = 10

    def __post_init__(self):
        n = type(self).__name__
        check_choice(self.logger, f"{n}.logger", _LOGGERS)
        self.grad_interaction_every = check_int(
            self.grad_interaction_every, f"{n}.grad_interaction_every", low=0
        )

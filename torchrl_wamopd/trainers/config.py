"""OPDConfig: the whole OPD recipe as data (the paper's protocol is the default)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Literal

from torchrl_wamopd.objectives._common import PENALTIES
from torchrl_wamopd.utils.checks import (
    SCREENING_SEEDS,
    check_bool,
    check_choice,
    check_float,
    check_int,
    check_seed,
    check_seeds,
    screening_seeds,
)
from torchrl_wamopd.utils.io import atomic_write_json, read_json

__all__ = [
    "CONTEXT_SOURCES",
    "DEFAULT_RECIPE",
    "OPD_RECIPES",
    "JsonConfig",
    "OPDConfig",
    "beta_at",
    "extends_rounds",
    "opd_recipe",
]

_MODES = ("fixed_package", "iterative")
_BETA = ("none", "constant", "linear", "exponential")
_LABEL_MODES = ("coherent", "exact_condition")
_LOGGERS = ("csv", "tensorboard", "wandb")
#: Where :class:`OPDConfig` ``context_source`` takes the labelled contexts from.
CONTEXT_SOURCES = ("student", "teacher", "demos")


def _as_sequence(value, name: str) -> tuple:
    if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple, range)):
        raise TypeError(f"{name} must be a list of ints, got {value!r}")
    return tuple(value)


def beta_at(schedule: str, round_index: int, *, beta0: float, rounds: int, decay: float) -> float:
    """DAgger mixing probability for a round (0-based).

    ``constant``: ``beta0``; ``linear``: from ``beta0`` down to 0 at the last round;
    ``exponential``: ``beta0 * decay**round``; ``none``: 0 (only the student acts).

    Examples:
        >>> [beta_at("linear", r, beta0=1.0, rounds=3, decay=0.5) for r in range(3)]
        [1.0, 0.5, 0.0]
        >>> beta_at("exponential", 2, beta0=0.8, rounds=5, decay=0.5)
        0.2
    """
    if schedule not in _BETA:
        raise ValueError(f"beta_schedule must be one of {_BETA}, got {schedule!r}")
    if schedule == "none":
        return 0.0
    if schedule == "constant":
        return float(beta0)
    if schedule == "linear":
        return float(beta0) * (1.0 - round_index / max(rounds - 1, 1))
    return float(beta0) * float(decay) ** round_index


def extends_rounds(stored: OPDConfig, config: OPDConfig) -> bool:
    """Whether ``config`` is ``stored`` with more rounds, and rounds 1..stored.rounds of
    a fresh ``config`` run would be exactly those of the stored run (iterative mode, a
    beta schedule that ignores the round count).

    Examples:
        >>> a = OPDConfig(mode="iterative", rounds=3)
        >>> extends_rounds(a, replace(a, rounds=6)), extends_rounds(replace(a, rounds=6), a)
        (True, False)
        >>> extends_rounds(a, replace(a, rounds=6, lr=1e-3))
        False
        >>> lin = replace(a, beta_schedule="linear")
        >>> extends_rounds(lin, replace(lin, rounds=6))
        False
    """
    if config.mode != "iterative" or config.rounds <= stored.rounds:
        return False
    if config.beta_schedule == "linear":  # beta of every round depends on the count
        return False
    return replace(stored, rounds=config.rounds) == config


class JsonConfig:
    """Mixin for config dataclasses: JSON round-trips with errors that name the field / file.

    Tuples become lists in JSON and are turned back into tuples by ``__post_init__``.
    """

    def to_dict(self) -> dict:
        """JSON-able dict."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict):
        """Inverse of :meth:`to_dict`; unknown keys raise ``KeyError`` naming them."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise KeyError(f"unknown {cls.__name__} fields {unknown}; known: {sorted(known)}")
        return cls(**data)

    def save(self, path: str | Path) -> Path:
        """Write the config as JSON (atomically: a crash leaves the old file or the new)."""
        return atomic_write_json(path, self.to_dict())

    @classmethod
    def load(cls, path: str | Path):
        """Read a config written by :meth:`save` (errors name the file)."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no {cls.__name__} at {path}")
        data = read_json(path, what=f"{cls.__name__} file")
        if not isinstance(data, dict):
            raise ValueError(f"{cls.__name__} file {path} must hold a JSON object")
        return cls.from_dict(data)


@dataclass
class OPDConfig(JsonConfig):
    """Configuration of an OPD run; JSON round-trips, so a run's config is data.

    Defaults reproduce the paper's protocol (DESIGN §4): 8 student trajectories, 160
    labelled macro-step contexts, rank-8 JointLoRA, AdamW lr 2e-5, batch 4, 3 epochs
    = 120 optimiser steps, losses weighted (1, 1, 0.2), checkpoint chosen on a
    screening split of 10 scenes x 2 banks by the predeclared disagreement-first rule.

    Attributes:
        task: ManiSkill task id.
        mode: ``"fixed_package"`` (the paper: collect once, train ``epochs`` epochs) or
            ``"iterative"`` (``rounds`` of fresh collection, labelling and ``epochs``
            epochs each).
        num_trajectories: student trajectories per package (or round).
        contexts: labelled macro-step contexts per package (or round); episodes are
            ``contexts // num_trajectories`` macro-steps long.
        epochs: epochs over the package (per round in iterative mode).
        batch_size, lr, weight_decay, grad_clip: the optimiser.
        lora_rank, lora_alpha: JointLoRA on every shared-block Linear.
        video_coeff, action_coeff, flow_coeff, delta, penalty, action_only: OPDLoss.
        label_mode: ``"coherent"`` (paper) or ``"exact_condition"``.
        label_batch_size: contexts per teacher call.
        rounds, aggregate, beta_schedule, beta0, beta_decay: iterative mode.
        screening_seeds, screening_banks: the screening split (disjoint from
            evaluation seeds) the student is rolled out on after every iteration
            (default 10 scenes x 2 banks).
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
        ema_decay: Polyak averaging of the adapters (``0``: off). With ``d > 0`` the
            policy (the student that collects, is screened, checkpointed and selected)
            is an exponential moving average of the optimised adapters with decay
            ``min(d, (1 + n) / (10 + n))`` after step ``n``
            (:class:`~torchrl_wamopd.trainers.opd_ema.AdapterEMA`); the optimiser goes
            on from the raw adapters. No extra env step.
        label_noise_scale: the teacher's temperature when it labels: its label solves
            start from this multiple of their noise (``1``: the trained sampler; ``0``:
            its deterministic solve; :class:`~torchrl_wamopd.transforms.TeacherLabeler`'s
            ``noise_scale``). The teacher that acts (DAgger mixing) and the
            disagreement yardstick keep scale 1.
        act_noise_scale: the student's temperature when it acts: it collects (and is
            screened for success, and re-solves ``label_draws`` copies) from this
            multiple of its noise, and the scaled noise is what is stored and trained on,
            so OPD is on-policy for a student deployed at
            ``WAMPolicy(noise_scale=act_noise_scale)``. ``1``: the trained sampler;
            ``None``: the release card's student deployment temperature
            (:meth:`~torchrl_wamopd.releases.Release.noise_scale`), filled in by
            :meth:`resolved` where the release is loaded. The disagreement yardstick
            keeps scale 1, and shared-noise labels start from the noise the student
            consumed (the scaled one).
        context_source: where the labelled contexts come from. ``"student"`` (OPD):
            the student's own closed-loop roll-outs (DAgger-mixed in iterative mode).
            ``"teacher"`` (off-policy distillation): the teacher's closed-loop
            roll-outs, the teacher executing every chunk at scale 1 (the beta fields
            are unused). ``"demos"`` (off-policy distillation): macro-steps of fresh
            motion-planner demonstrations on fresh scenes (``DemoContextSource``).
            Everything else (adapters, optimiser, teacher labels,
            label count, selection) is OPD's; the env steps of every source are the
            control steps the simulator ran to produce the contexts.
        calibration_trajectories: disjoint student trajectories whose labelled OPD loss
            is the third selection criterion (0 disables it).
        seed: every random choice of the run derives from it.
        logger: ``"csv"``, ``"tensorboard"`` or ``"wandb"``.
        grad_interaction_every: log the video/action gradient cosine every N steps.
        collector_backend: ``"local"`` (a TorchRL ``Collector`` in this process) or ``"ray"``
            (TorchRL's ``RayCollector``: one Ray actor collects with the current student
            weights; needs ``pip install -e ".[ray]"``; same contexts as ``"local"``).

    Examples:
        >>> cfg = OPDConfig()
        >>> cfg.optim_steps_per_epoch, cfg.total_optim_steps, cfg.macro_steps_per_trajectory
        (40, 120, 20)
        >>> OPDConfig.from_dict(cfg.to_dict()) == cfg
        True
        >>> OPDConfig(flow_coeff=-0.2)
        Traceback (most recent call last):
        ...
        ValueError: OPDConfig.flow_coeff must be >= 0.0, got -0.2
    """

    task: str = "PickCube-v1"
    mode: Literal["fixed_package", "iterative"] = "fixed_package"
    num_trajectories: int = 8
    contexts: int = 160
    epochs: int = 3
    batch_size: int = 4
    lr: float = 2e-5
    weight_decay: float = 0.0
    grad_clip: float | None = 1.0
    lora_rank: int = 8
    lora_alpha: float = 16.0
    video_coeff: float = 1.0
    action_coeff: float = 1.0
    flow_coeff: float = 0.2
    delta: float = 1.0
    penalty: Literal["pseudo_huber", "huber", "l2"] = "pseudo_huber"
    action_only: bool = False
    label_mode: Literal["coherent", "exact_condition"] = "coherent"
    label_batch_size: int = 32
    rounds: int = 1
    aggregate: bool = True
    beta_schedule: Literal["none", "constant", "linear", "exponential"] = "none"
    beta0: float = 0.5
    beta_decay: float = 0.5
    screening_seeds: tuple[int, ...] = field(default_factory=screening_seeds)
    screening_banks: tuple[int, ...] = (0, 1)
    screening_macro_steps: int | None = None
    selection: Literal["disagreement", "screening"] = "disagreement"
    selection_includes_start: bool = True
    disagreement_draws: int = 2
    disagreement_noise: Literal["independent", "shared"] = "independent"
    label_noise: Literal["independent", "shared"] = "independent"
    label_draws: int = 1
    ema_decay: float = 0.0
    label_noise_scale: float = 1.0
    act_noise_scale: float | None = 1.0
    context_source: Literal["student", "teacher", "demos"] = "student"
    calibration_trajectories: int = 2
    seed: int = 0
    logger: Literal["csv", "tensorboard", "wandb"] = "csv"
    grad_interaction_every: int = 10
    collector_backend: Literal["local", "ray"] = "local"

    def __post_init__(self):
        n = type(self).__name__
        if not isinstance(self.task, str) or not self.task:
            raise TypeError(f"{n}.task must be a non-empty task id, got {self.task!r}")
        check_choice(self.mode, f"{n}.mode", _MODES)
        for name in ("num_trajectories", "contexts", "epochs", "batch_size", "rounds",
                     "lora_rank", "label_batch_size"):  # fmt: skip
            setattr(self, name, check_int(getattr(self, name), f"{n}.{name}", low=1))
        for name in ("calibration_trajectories", "grad_interaction_every"):
            setattr(self, name, check_int(getattr(self, name), f"{n}.{name}", low=0))
        if self.contexts < self.num_trajectories:
            raise ValueError(
                f"{n}.contexts ({self.contexts}) must be >= num_trajectories "
                f"({self.num_trajectories}): each trajectory needs a macro-step"
            )
        if self.mode == "fixed_package" and self.rounds != 1:
            raise ValueError(
                f"{n}.rounds = {self.rounds} > 1 needs mode='iterative' (fixed_package has 1)"
            )
        self.lr = check_float(self.lr, f"{n}.lr", low=0.0, low_open=True)
        self.weight_decay = check_float(self.weight_decay, f"{n}.weight_decay", low=0.0)
        if self.grad_clip is not None:
            self.grad_clip = check_float(self.grad_clip, f"{n}.grad_clip", low=0.0, low_open=True)
        self.lora_alpha = check_float(self.lora_alpha, f"{n}.lora_alpha", low=0.0, low_open=True)
        for name in ("video_coeff", "action_coeff", "flow_coeff"):
            setattr(self, name, check_float(getattr(self, name), f"{n}.{name}", low=0.0))
        self.delta = check_float(self.delta, f"{n}.delta", low=0.0, low_open=True)
        check_choice(self.penalty, f"{n}.penalty", PENALTIES)
        check_bool(self.action_only, f"{n}.action_only")
        check_choice(self.label_mode, f"{n}.label_mode", _LABEL_MODES)
        check_bool(self.aggregate, f"{n}.aggregate")
        check_choice(self.beta_schedule, f"{n}.beta_schedule", _BETA)
        self.beta0 = check_float(self.beta0, f"{n}.beta0", low=0.0, high=1.0)
        self.beta_decay = check_float(self.beta_decay, f"{n}.beta_decay", low=0.0, high=1.0)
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
        check_choice(self.label_noise, f"{n}.label_noise", ("independent", "shared"))
        self.label_draws = check_int(self.label_draws, f"{n}.label_draws", low=1)
        if self.label_draws > 1 and self.label_noise != "shared":
            raise ValueError(
                f"{n}.label_draws = {self.label_draws} > 1 needs label_noise='shared' (the "
                f"extra draws are labelled from their own noise), got {self.label_noise!r}"
            )
        self.ema_decay = check_float(self.ema_decay, f"{n}.ema_decay", low=0.0, high=1.0)
        if self.ema_decay >= 1.0:
            raise ValueError(f"{n}.ema_decay must be < 1 (1 would never move), got 1.0")
        self.label_noise_scale = check_float(
            self.label_noise_scale, f"{n}.label_noise_scale", low=0.0
        )
        if self.act_noise_scale is not None:
            self.act_noise_scale = check_float(
                self.act_noise_scale, f"{n}.act_noise_scale", low=0.0
            )
        check_choice(self.context_source, f"{n}.context_source", CONTEXT_SOURCES)
        self.seed = check_seed(self.seed, f"{n}.seed")
        check_choice(self.logger, f"{n}.logger", _LOGGERS)
        check_choice(self.collector_backend, f"{n}.collector_backend", ("local", "ray"))

    def resolved(self, student_noise_scale: float) -> OPDConfig:
        """A copy whose ``act_noise_scale=None`` is ``student_noise_scale`` (a float stays).

        Args:
            student_noise_scale: the release card's student deployment temperature
                (:meth:`~torchrl_wamopd.releases.Release.noise_scale` of ``"student"``).

        Examples:
            >>> OPDConfig(act_noise_scale=None).resolved(0.4).act_noise_scale
            0.4
            >>> OPDConfig(act_noise_scale=1.0).resolved(0.4).act_noise_scale
            1.0
        """
        if self.act_noise_scale is not None:
            return self
        return replace(self, act_noise_scale=float(student_noise_scale))

    @property
    def macro_steps_per_trajectory(self) -> int:
        """Episode length (macro-steps) so that trajectories x length = contexts."""
        return self.contexts // self.num_trajectories

    @property
    def screening_episode_steps(self) -> int:
        """Screening episode length: ``screening_macro_steps``, else the trajectory length."""
        return self.screening_macro_steps or self.macro_steps_per_trajectory

    @property
    def optim_steps_per_epoch(self) -> int:
        """One pass over a package of ``contexts`` (times ``label_draws``) at ``batch_size``."""
        return math.ceil(self.contexts * self.label_draws / self.batch_size)

    @property
    def iterations(self) -> int:
        """Outer trainer iterations: epochs (fixed package) or rounds (iterative)."""
        return self.epochs if self.mode == "fixed_package" else self.rounds

    @property
    def total_optim_steps(self) -> int:
        """Optimiser steps of the whole run (without aggregation growth)."""
        per_round = self.optim_steps_per_epoch * self.epochs
        return per_round if self.mode == "fixed_package" else per_round * self.rounds


#: OPD settings that differ from :class:`OPDConfig`'s defaults (the paper's protocol)
#: and serve every task: iterative aggregation over 6 rounds of 160 fresh contexts from
#: 8 trajectories, lr 3e-4, 3 epochs per round, DAgger mixing in which the teacher
#: executes a chunk with probability 0.5, 0.25, ... (exponential, beta0 0.5, decay 0.5),
#: the student collecting at its release card's deployment temperature
#: (``act_noise_scale=None``), and the action-only update (``action_only=True``: the
#: adapters learn from the action and flow-matching terms; the student's plan is still
#: predicted and still conditions its chunk). ``wamopd opd`` and ``wamopd quickstart`` run
#: it unless ``--recipe paper`` is given; ``OPDConfig()`` itself stays the paper's recipe.
DEFAULT_RECIPE: dict = {
    "mode": "iterative",
    "rounds": 6,
    "contexts": 160,
    "num_trajectories": 8,
    "lr": 3e-4,
    "aggregate": True,
    "epochs": 3,
    "beta_schedule": "exponential",
    "beta0": 0.5,
    "beta_decay": 0.5,
    "act_noise_scale": None,
    "action_only": True,
}

#: The named OPD recipes: ``OPDConfig`` field overrides of its defaults. ``"default"``
#: is :data:`DEFAULT_RECIPE`; ``"paper"`` the paper's protocol (no override). Any other
#: setting is an ``OPDConfig`` JSON file read by ``--config``.
OPD_RECIPES: dict[str, dict] = {"default": DEFAULT_RECIPE, "paper": {}}


def opd_recipe(name: str, **overrides) -> OPDConfig:
    """The :class:`OPDConfig` of a named recipe (:data:`OPD_RECIPES`), with ``overrides``.

    Args:
        name: ``"default"`` or ``"paper"``.

    Keyword Args:
        **overrides: ``OPDConfig`` fields that replace the recipe's.

    Raises:
        ValueError: ``name`` is not a named recipe.

    Examples:
        >>> opd_recipe("paper").total_optim_steps
        120
        >>> c = opd_recipe("default", task="PullCube-v1")
        >>> c.mode, c.rounds, c.beta_schedule, c.act_noise_scale
        ('iterative', 6, 'exponential', None)
        >>> opd_recipe("long_iter")
        Traceback (most recent call last):
        ...
        ValueError: unknown OPD recipe 'long_iter'; choose one of ['default', 'paper'] (any other setting is an OPDConfig JSON file for --config)
    """
    if name not in OPD_RECIPES:
        raise ValueError(
            f"unknown OPD recipe {name!r}; choose one of {sorted(OPD_RECIPES)} (any other "
            "setting is an OPDConfig JSON file for --config)"
        )
    return OPDConfig(**{**OPD_RECIPES[name], **overrides})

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
    "DEFAULT_RECIPE",
    "OPD_RECIPES",
    "TASK_RECIPES",
    "JsonConfig",
    "OPDConfig",
    "beta_at",
    "default_recipe",
    "extends_rounds",
    "opd_recipe",
]

_MODES = ("fixed_package", "iterative")
_BETA = ("none", "constant", "linear", "exponential")
_LABEL_MODES = ("coherent", "exact_condition")
_LOGGERS = ("csv", "tensorboard", "wandb")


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
            (within 5 %) broken by screening success; ``"screening"``: the round-1
            order (success, then progress, then calibration loss). Without
            screening seeds the rule has no data and the last iteration is selected.
        selection_includes_start: the released student (its screening before the
            first update) is a candidate of the rule too, so a run whose every update
            measures worse keeps it (``False``: round 13's rule, trained iterations only).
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
            ``WAMPolicy(noise_scale=act_noise_scale)``. ``1``: the trained sampler. The
            disagreement yardstick keeps scale 1, and shared-noise labels start from the
            noise the student consumed (the scaled one).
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
    act_noise_scale: float = 1.0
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
        self.act_noise_scale = check_float(self.act_noise_scale, f"{n}.act_noise_scale", low=0.0)
        self.seed = check_seed(self.seed, f"{n}.seed")
        check_choice(self.logger, f"{n}.logger", _LOGGERS)
        check_choice(self.collector_backend, f"{n}.collector_backend", ("local", "ray"))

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


#: Named OPD recipes: ``OPDConfig`` fields that differ from its defaults (the paper's).
#:
#: * ``"paper"``: the paper's 160 contexts, lr 2e-5, 3 epochs = 120 steps. On this
#:   project's small WAMs it moves the adapters by 0.4 % of the weight norm.
#: * ``"scaled"``: 480 contexts, lr 3e-4, 3 epochs = 360 steps.
#: * ``"scaled_shared"`` / ``"scaled_action"``: ``scaled`` with shared label noise / the
#:   action term only.
#: * ``"scaled_iter"``: iterative aggregate, 3 rounds x 160 contexts (the same 480
#:   collected contexts as ``scaled``), lr 3e-4, 3 epochs per round.
#: * ``"long_iter"``: ``scaled_iter`` for 6 rounds, with DAgger mixing (the teacher
#:   acts with probability 0.5, 0.25, ... : exponential, beta0 0.5, decay 0.5).
#:
#: :data:`DEFAULT_RECIPE` is the one a predeclared protocol chose on screening seeds
#: only: the lowest mean on-policy action disagreement over 3 training seeds on the
#: packaged PullCube-v1 pair. ``scaled_iter`` won among the first five
#: (experiments/PullCube-v1/opd_default/PROTOCOL.md, round 10) and ``long_iter`` won
#: against it (experiments/PullCube-v1/opd_long/PROTOCOL.md, round 13: 0.42x against
#: 0.53x the released student's disagreement).
_SCALED_ITER = {
    "mode": "iterative",
    "rounds": 3,
    "contexts": 160,
    "num_trajectories": 8,
    "lr": 3e-4,
    "aggregate": True,
    "epochs": 3,
}
OPD_RECIPES: dict[str, dict] = {
    "paper": {},
    "scaled": {"contexts": 480, "num_trajectories": 24, "lr": 3e-4},
    "scaled_shared": {"contexts": 480, "num_trajectories": 24, "lr": 3e-4, "label_noise": "shared"},
    "scaled_action": {"contexts": 480, "num_trajectories": 24, "lr": 3e-4, "action_only": True},
    "scaled_iter": _SCALED_ITER,
    "long_iter": {**_SCALED_ITER, "rounds": 6, "beta_schedule": "exponential", "beta0": 0.5,
                  "beta_decay": 0.5},
}  # fmt: skip
#: ``long_iter`` with the labels and the screening disagreement both solved from the
#: noise the student consumed: for plan-reading (video-first) pairs, whose teacher's own
#: draws differ more than the released student does from their mean (round 14,
#: docs/experiments.md). DrawSVG-v1's default in round 15, chosen there on screening
#: seeds only.
OPD_RECIPES["shared_long"] = {**OPD_RECIPES["long_iter"], "label_noise": "shared",
                              "disagreement_noise": "shared"}  # fmt: skip
#: ``scaled_iter`` (3 rounds, the student acting in every round) with the labels and the
#: screening disagreement both solved from the noise the student consumed. DrawSVG-v1's
#: default (:data:`TASK_RECIPES`), chosen against ``shared_long`` on screening seeds only
#: (round 16).
OPD_RECIPES["shared_iter"] = {**_SCALED_ITER, "label_noise": "shared",
                              "disagreement_noise": "shared"}  # fmt: skip
#: ``shared_iter`` with 16 noise draws labelled per collected context
#: (``label_draws``): 16x the optimiser steps for no extra env step. DrawSVG-v1's
#: default (:data:`TASK_RECIPES`, round 20): its screening disagreement is 0.46x the
#: released student's (``shared_iter``: 0.80x) and its success on fresh screening
#: scenes is within 5 pp of ``shared_iter``'s (experiments/DrawSVG-v1/noise_draws_choice/).
OPD_RECIPES["shared_iter_k16"] = {**OPD_RECIPES["shared_iter"], "label_draws": 16}
#: ``long_iter`` whose policy is the Polyak average of the adapters (``ema_decay``
#: 0.995 with warm-up): the student that collects, is screened and is selected
#: averages over the optimiser's recent steps, at no extra env step
#: (experiments/PushCube-v1/ema_choice/, round 22).
OPD_RECIPES["long_iter_ema"] = {**OPD_RECIPES["long_iter"], "ema_decay": 0.995}
#: ``long_iter`` labelled by the teacher's deterministic solve (``label_noise_scale``
#: 0): on PushCube-v1's screening split the teacher at noise scale 0 succeeds on 130
#: of 160 units against 114 at scale 1 (experiments/PushCube-v1/temperature/, round 23).
#: Its students are worse, not better: 61.2 % held-out on seeds 0-2 against
#: ``long_iter``'s 66.9 %, and 59.4 % on fresh seeds 3-5 (docs/experiments.md).
OPD_RECIPES["long_iter_cool"] = {**OPD_RECIPES["long_iter"], "label_noise_scale": 0.0}
#: ``long_iter`` on-policy at deployment temperature 0.4 (``act_noise_scale``): the
#: student collects, trains and is deployed (``WAMPolicy(noise_scale=0.4)``; ``wamopd
#: compare`` evaluates it so) from 0.4 times its noise. 0.4 was chosen on PushCube-v1
#: screening scenes; with ``--no-screen`` it reached the teacher on held-out units on
#: seeds 3-5 and again on fresh seeds 6-8 at 8 000 env steps
#: (experiments/PushCube-v1/screen_free/, round 24). Not a default yet.
OPD_RECIPES["long_iter_act"] = {**OPD_RECIPES["long_iter"], "act_noise_scale": 0.4}

#: The recipe ``wamopd opd`` and ``wamopd quickstart`` run unless ``--recipe`` says
#: otherwise or :data:`TASK_RECIPES` names one for the task (``OPDConfig()`` itself
#: stays the paper's recipe).
DEFAULT_RECIPE = "long_iter"

#: A packaged release's own default, where a predeclared protocol chose it on that
#: release's screening seeds only. DrawSVG-v1 (the video-first pair): ``shared_long``
#: against ``long_iter`` (experiments/DrawSVG-v1/recipe_choice/), then ``shared_iter``
#: against ``shared_long`` (experiments/DrawSVG-v1/shared_iter_choice/), each on
#: screening success by a 5 pp margin, then ``shared_iter_k16`` against ``shared_iter``
#: (experiments/DrawSVG-v1/noise_draws_choice/, amendment 1: lower screening
#: disagreement, and screening success on fresh scenes no more than 5 pp lower).
#: PushCube-v1 kept ``long_iter`` against ``shared_long`` by the success rule
#: (experiments/PushCube-v1/recipe_choice/).
TASK_RECIPES: dict[str, str] = {"DrawSVG-v1": "shared_iter_k16"}


def default_recipe(task: str | None = None) -> str:
    """The recipe ``wamopd opd`` / ``quickstart`` run for ``task`` without ``--recipe``.

    Examples:
        >>> default_recipe("PushCube-v1"), default_recipe("DrawSVG-v1"), default_recipe()
        ('long_iter', 'shared_iter_k16', 'long_iter')
    """
    return TASK_RECIPES.get(task, DEFAULT_RECIPE)


def opd_recipe(name: str, **overrides) -> OPDConfig:
    """The :class:`OPDConfig` of a named recipe (:data:`OPD_RECIPES`), with ``overrides``.

    Examples:
        >>> opd_recipe("scaled", task="PullCube-v1").total_optim_steps
        360
        >>> opd_recipe("paper").total_optim_steps
        120
        >>> opd_recipe(DEFAULT_RECIPE).mode, opd_recipe(DEFAULT_RECIPE).rounds
        ('iterative', 6)
        >>> c = opd_recipe("shared_long")
        >>> c.rounds, c.beta_schedule, c.label_noise, c.disagreement_noise
        (6, 'exponential', 'shared', 'shared')
        >>> c = opd_recipe("shared_iter")
        >>> c.rounds, c.beta_schedule, c.label_noise, c.disagreement_noise
        (3, 'none', 'shared', 'shared')
        >>> opd_recipe("shared_iter_k16").label_draws
        16
        >>> opd_recipe("long_iter_ema").ema_decay, opd_recipe("long_iter_ema").rounds
        (0.995, 6)
        >>> opd_recipe("fast")
        Traceback (most recent call last):
        ...
        ValueError: unknown OPD recipe 'fast'; choose one of ['long_iter', 'long_iter_act', 'long_iter_cool', 'long_iter_ema', 'paper', 'scaled', 'scaled_action', 'scaled_iter', 'scaled_shared', 'shared_iter', 'shared_iter_k16', 'shared_long']
    """
    if name not in OPD_RECIPES:
        raise ValueError(f"unknown OPD recipe {name!r}; choose one of {sorted(OPD_RECIPES)}")
    return OPDConfig(**{**OPD_RECIPES[name], **overrides})

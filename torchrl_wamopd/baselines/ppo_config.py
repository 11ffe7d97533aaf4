"""The configs of the PPO baselines: PPO from scratch and PPO post-training of a student.

Both share :class:`PPOBaseConfig`: the task, reward, budgets, seed, initial policy
spread and two sections, :class:`PPOUpdateConfig` (GAE, the clipped loss, the
optimiser) and :class:`PPORunConfig` (evaluation, checkpoints, logger, threads);
:class:`PPOConfig` and :class:`StudentPPOConfig` add only their own fields. A config's
JSON form (:meth:`~PPOBaseConfig.to_dict`) is one flat object of every leaf field,
the form ``config.json`` files and checkpoints always had (leaf names are unique);
:meth:`~PPOBaseConfig.from_dict` reads it, or the sections as nested objects.

Torch-free, so the command line builds their options without loading torch; the runs
are in :mod:`~torchrl_wamopd.baselines.ppo` and :mod:`~torchrl_wamopd.baselines.ppo_student`.

Examples:
    >>> from torchrl_wamopd.baselines.ppo_config import PPOConfig, StudentPPOConfig
    >>> PPOConfig().reward, StudentPPOConfig().reward
    ('dense', 'sparse')
    >>> cfg = StudentPPOConfig(update={"lr": 5e-4})
    >>> cfg.update.lr, cfg.update.gamma, StudentPPOConfig.from_dict(cfg.to_dict()) == cfg
    (0.0005, 0.9, True)
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from typing import Any, ClassVar

from torchrl_wamopd.utils.checks import (
    check_bool,
    check_choice,
    check_float,
    check_int,
    check_seed,
)

__all__ = [
    "CONTROL_MODES",
    "REWARD_MODES",
    "PPOBaseConfig",
    "PPOConfig",
    "PPORunConfig",
    "PPOUpdateConfig",
    "StudentPPOConfig",
    "check_ppo_floats",
]

REWARD_MODES = {"dense": "normalized_dense", "sparse": "sparse"}
"""``PPOConfig.reward`` / ``StudentPPOConfig.reward`` -> ManiSkill ``reward_mode``."""

CONTROL_MODES = (
    "pd_joint_delta_pos", "pd_joint_pos", "pd_joint_target_delta_pos", "pd_joint_vel",
    "pd_joint_pos_vel", "pd_joint_delta_pos_vel", "pd_ee_delta_pos", "pd_ee_delta_pose",
    "pd_ee_pose", "pd_ee_pose_quat", "pd_ee_target_delta_pos", "pd_ee_target_delta_pose",
    "pd_ee_delta_pose_align", "pd_base_vel", "pd_joint_pos_dual_arm",
    "pd_joint_delta_pos_dual_arm", "pd_joint_delta_pos_stiff_body",
)  # fmt: skip
"""``PPOConfig.control_mode``: ManiSkill's controller names (``mani_skill.agents``); whether
the task's robot has the one named is checked when the env is made."""


@dataclasses.dataclass(kw_only=True)
class PPOUpdateConfig:
    """The PPO update: GAE, the clipped loss and its optimiser (defaults: ManiSkill's PPO).

    Attributes:
        gamma: discount (per TorchRL step: a control step, or a student's macro-step).
        gae_lambda: GAE lambda.
        clip_epsilon: PPO ratio clip.
        update_epochs: passes over each batch.
        num_minibatches: minibatches per pass.
        lr: Adam learning rate (of the policy's parameters).
        vf_coeff: CleanRL's value coefficient; the loss is ``vf_coeff * 0.5 * MSE``.
        max_grad_norm: gradient-norm clip.
        target_kl: stop the epochs of an iteration once the approximate KL of the last
            epoch exceeds it; ``None`` never stops early.
        reward_scale: multiplies the reward before GAE.

    Examples:
        >>> PPOUpdateConfig(gamma=1.5)
        Traceback (most recent call last):
        ...
        ValueError: PPOUpdateConfig.gamma must be <= 1.0, got 1.5
    """

    gamma: float = 0.8
    gae_lambda: float = 0.9
    clip_epsilon: float = 0.2
    update_epochs: int = 4
    num_minibatches: int = 32
    lr: float = 3e-4
    vf_coeff: float = 0.5
    max_grad_norm: float = 0.5
    target_kl: float | None = 0.1
    reward_scale: float = 1.0

    def __post_init__(self) -> None:
        n = type(self).__name__
        for name in ("update_epochs", "num_minibatches"):
            check_int(getattr(self, name), f"{n}.{name}", low=1)
        check_float(self.gamma, f"{n}.gamma", low=0.0, high=1.0)
        check_float(self.gae_lambda, f"{n}.gae_lambda", low=0.0, high=1.0)
        check_float(self.clip_epsilon, f"{n}.clip_epsilon", low=0.0, low_open=True)
        check_float(self.lr, f"{n}.lr", low=0.0, low_open=True)
        check_float(self.vf_coeff, f"{n}.vf_coeff", low=0.0)
        check_float(self.max_grad_norm, f"{n}.max_grad_norm", low=0.0, low_open=True)
        if self.target_kl is not None:
            check_float(self.target_kl, f"{n}.target_kl", low=0.0, low_open=True)
        check_float(self.reward_scale, f"{n}.reward_scale", low=0.0, low_open=True)


@dataclasses.dataclass(kw_only=True)
class PPORunConfig:
    """How a PPO run evaluates, checkpoints and logs while it trains.

    Attributes:
        eval_every: evaluate the deterministic (mean) policy every this many iterations
            (0: only at the end).
        eval_episodes: episodes per evaluation.
        checkpoint_every: write ``checkpoint.pt`` every this many iterations (and
            always at the end).
        logger: TorchRL logger type (``"csv"``, ``"tensorboard"``, ``"wandb"``, ...).
        num_threads: torch intra-op threads while training (restored after);
            ``None`` leaves them. 1 by default: on a small shared CPU, intra-op
            threads contend with the simulator and other processes (a student
            call took 24 ms on 1 thread and 0.8-2.4 s on 2 threads, 2 busy cores).

    Examples:
        >>> PPORunConfig(checkpoint_every=0)
        Traceback (most recent call last):
        ...
        ValueError: PPORunConfig.checkpoint_every must be >= 1, got 0
    """

    eval_every: int = 10
    eval_episodes: int = 8
    checkpoint_every: int = 5
    logger: str = "csv"
    num_threads: int | None = 1

    def __post_init__(self) -> None:
        n = type(self).__name__
        check_int(self.eval_every, f"{n}.eval_every", low=0)
        check_int(self.eval_episodes, f"{n}.eval_episodes", low=0)
        check_int(self.checkpoint_every, f"{n}.checkpoint_every", low=1)
        if self.num_threads is not None:
            check_int(self.num_threads, f"{n}.num_threads", low=1)
        if not isinstance(self.logger, str) or not self.logger:
            raise TypeError(f"{n}.logger must be a logger name, got {self.logger!r}")


def check_ppo_floats(cfg) -> None:
    """Checks the float hyper-parameters of a PPO config's ``update`` section (errors name them)."""
    PPOUpdateConfig.__post_init__(cfg.update)
    check_float(cfg.init_log_std, f"{type(cfg).__name__}.init_log_std")


#: The sections of every PPO config: field -> section class.
_SECTIONS = {"update": PPOUpdateConfig, "run": PPORunConfig}


@dataclasses.dataclass(kw_only=True)
class PPOBaseConfig:
    """What both PPO baselines share; :class:`PPOConfig` and :class:`StudentPPOConfig` add theirs.

    Budgets count env control steps (one ManiSkill control step; a student's macro-step
    counts its chunk ``H``).

    Attributes:
        task: ManiSkill task id.
        reward: ``"dense"`` (ManiSkill's ``normalized_dense`` reward, in [0, 1] per
            step) or ``"sparse"`` (ManiSkill's ``sparse``: 1 on success).
        total_frames: the training budget, in env control steps.
        frames_per_batch: env control steps per PPO iteration (summed over workers).
        seed: seeds network init, the envs and the replay sampler.
        init_log_std: initial log standard deviation of the Gaussian.
        update: the PPO update (:class:`PPOUpdateConfig`); a mapping gives fields over
            the class's default section.
        run: evaluation, checkpoints, logger, threads (:class:`PPORunConfig`); a mapping
            gives fields over the class's default section.

    Examples:
        >>> PPOConfig(reward="shaped")
        Traceback (most recent call last):
        ...
        ValueError: PPOConfig.reward must be 'dense' or 'sparse', got 'shaped'
        >>> PPOConfig.from_dict({"lr": 1e-3, "eval_every": 0}).update.lr  # a flat config.json
        0.001
    """

    #: the default sections of the class (a mapping given for a section goes over them)
    default_sections: ClassVar[dict[str, dict]] = {}

    task: str = "PushCube-v1"
    reward: str = "dense"
    total_frames: int = 100_000
    frames_per_batch: int = 2000
    seed: int = 1
    init_log_std: float = -0.5
    update: PPOUpdateConfig = dataclasses.field(default_factory=PPOUpdateConfig)
    run: PPORunConfig = dataclasses.field(default_factory=PPORunConfig)

    @classmethod
    def _section(cls, name: str, value) -> Any:
        section = _SECTIONS[name]
        if isinstance(value, section):
            return value
        if not isinstance(value, Mapping):
            raise TypeError(
                f"{cls.__name__}.{name} must be a {section.__name__} or a mapping of its "
                f"fields, got {value!r}"
            )
        known = {f.name for f in dataclasses.fields(section)}
        unknown = sorted(set(value) - known)
        if unknown:
            raise KeyError(f"{cls.__name__}.{name}: unknown {section.__name__} fields {unknown}")
        try:
            return section(**{**cls.default_sections.get(name, {}), **value})
        except (TypeError, ValueError) as err:  # name the field as the config holds it
            text = str(err).replace(f"{section.__name__}.", f"{cls.__name__}.{name}.")
            raise type(err)(text) from err

    def __post_init__(self) -> None:
        n = type(self).__name__
        for name in _SECTIONS:
            setattr(self, name, self._section(name, getattr(self, name)))
        if self.reward not in REWARD_MODES:
            raise ValueError(f"{n}.reward must be 'dense' or 'sparse', got {self.reward!r}")
        if not isinstance(self.task, str) or not self.task:
            raise TypeError(f"{n}.task must be a non-empty task id, got {self.task!r}")
        for name in ("total_frames", "frames_per_batch"):
            check_int(getattr(self, name), f"{n}.{name}", low=1)
        if self.total_frames < self.frames_per_batch:  # one batch would overrun the budget
            raise ValueError(
                f"{n}.total_frames={self.total_frames} must be >= frames_per_batch="
                f"{self.frames_per_batch} (the budget is collected in whole batches)"
            )
        check_ppo_floats(self)
        self.seed = check_seed(self.seed, f"{n}.seed")
        if not 1 <= self.update.num_minibatches <= self.frames_per_batch:
            raise ValueError(
                f"{n}.update.num_minibatches must be in [1, frames_per_batch="
                f"{self.frames_per_batch}], got {self.update.num_minibatches}"
            )

    @classmethod
    def flat_keys(cls) -> tuple[str, ...]:
        """The leaf fields of the sections, which :meth:`from_dict` reads at the top level.

        Examples:
            >>> "lr" in PPOConfig.flat_keys() and "eval_every" in PPOConfig.flat_keys()
            True
        """
        return tuple(f.name for s in _SECTIONS.values() for f in dataclasses.fields(s))

    @staticmethod
    def _widths(value, name: str) -> tuple[int, ...]:
        if not isinstance(value, (list, tuple)) or not value:
            raise TypeError(f"{name} must be a list of widths, got {value!r}")
        for h in value:
            check_int(h, f"{name} entry", low=1)
        return tuple(int(h) for h in value)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-friendly copy: one flat object of every leaf field (tuples become lists)."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name in _SECTIONS:
                out.update(dataclasses.asdict(value))
            else:
                out[f.name] = list(value) if isinstance(value, tuple) else value
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]):
        """Inverse of :meth:`to_dict`; also reads sections as nested objects (or both).

        Unknown keys raise ``KeyError`` naming them. A nested section's fields win over
        the same flat ones (the command line nests the flags it was given).
        """
        top = {f.name for f in dataclasses.fields(cls)}
        leaves = {name: {f.name for f in dataclasses.fields(s)} for name, s in _SECTIONS.items()}
        data: dict[str, Any] = {}
        sections: dict[str, dict] = {name: {} for name in _SECTIONS}
        nested: dict[str, dict] = {name: {} for name in _SECTIONS}
        unknown = []
        for key, value in d.items():
            if key in _SECTIONS:
                if isinstance(value, _SECTIONS[key]):
                    value = dataclasses.asdict(value)
                if not isinstance(value, Mapping):
                    raise TypeError(f"{cls.__name__}.{key} must be a mapping, got {value!r}")
                nested[key].update(value)
            elif key in top:
                data[key] = value
            else:
                owner = [name for name, names in leaves.items() if key in names]
                if owner:
                    sections[owner[0]][key] = value
                else:
                    unknown.append(key)
        if unknown:
            raise KeyError(f"unknown {cls.__name__} keys: {sorted(unknown)}")
        for name in _SECTIONS:
            data[name] = {**sections[name], **nested[name]}
        return cls(**data)


@dataclasses.dataclass(kw_only=True)
class PPOConfig(PPOBaseConfig):
    """Everything that determines a PPO-from-scratch run (and its checkpoint's shape).

    The shared fields and sections are :class:`PPOBaseConfig`'s (``update`` defaults:
    ManiSkill's PPO; ``total_frames`` / ``frames_per_batch``: env control steps, one
    TorchRL step of the state env being one control step).

    Attributes:
        control_mode: ManiSkill controller, one of :data:`CONTROL_MODES`; ManiSkill's PPO
            uses joint deltas.
        max_episode_steps: episode limit; ``None`` keeps the task's (50 for PushCube/PickCube).
        num_workers: CPU env processes (1 = in-process :class:`Collector`).
        anneal_lr: linearly anneal the learning rate to 0.
        entropy_coeff: entropy bonus (0 disables it, as in ManiSkill).
        hidden: MLP widths of actor and critic.

    Examples:
        >>> cfg = PPOConfig(frames_per_batch=400, update={"num_minibatches": 4})
        >>> u = cfg.update
        >>> (cfg.minibatch_size, u.gamma, u.gae_lambda, u.clip_epsilon, u.update_epochs)
        (100, 0.8, 0.9, 0.2, 4)
        >>> PPOConfig(frames_per_batch=1001)
        Traceback (most recent call last):
        ...
        ValueError: PPOConfig.frames_per_batch=1001 must be divisible by num_workers=2
    """

    control_mode: str = "pd_joint_delta_pos"
    max_episode_steps: int | None = None
    num_workers: int = 2
    anneal_lr: bool = False
    entropy_coeff: float = 0.0
    hidden: tuple[int, ...] = (256, 256, 256)

    def __post_init__(self) -> None:
        super().__post_init__()
        n = type(self).__name__
        if not isinstance(self.control_mode, str) or not self.control_mode:
            raise TypeError(f"{n}.control_mode must be a str, got {self.control_mode!r}")
        check_choice(self.control_mode, f"{n}.control_mode", CONTROL_MODES)
        check_int(self.num_workers, f"{n}.num_workers", low=1)
        if self.max_episode_steps is not None:
            check_int(self.max_episode_steps, f"{n}.max_episode_steps", low=1)
        check_bool(self.anneal_lr, f"{n}.anneal_lr")
        check_float(self.entropy_coeff, f"{n}.entropy_coeff", low=0.0)
        self.hidden = self._widths(self.hidden, f"{n}.hidden")
        if self.frames_per_batch % self.num_workers:
            raise ValueError(
                f"{n}.frames_per_batch={self.frames_per_batch} must be divisible by"
                f" num_workers={self.num_workers}"
            )

    @property
    def minibatch_size(self) -> int:
        """Transitions per gradient step (``frames_per_batch // update.num_minibatches``)."""
        return self.frames_per_batch // self.update.num_minibatches


@dataclasses.dataclass(kw_only=True)
class StudentPPOConfig(PPOBaseConfig):
    """Hyper-parameters of PPO post-training of a student; budgets in env control steps.

    A TorchRL step of the student's env is one macro-step of ``H`` (the student's
    chunk) control steps; ``total_frames`` and ``frames_per_batch`` count control
    steps, as :class:`PPOConfig`'s do, and must be multiples of ``H`` (:meth:`budgets`
    converts them). ``update.gamma`` and the episode length are per macro-step; the
    reward is summed over the executed chunk. Defaults differ from
    :class:`PPOConfig`'s: sparse reward, 16 000 / 1 600 env steps, seed 0, initial
    log-std -1.6 (0.2 action std), ``update`` gamma 0.9 (~0.987 per control step at
    H = 8), GAE lambda 0.95, 4 minibatches, lr 1e-4 (of the LoRA adapters and the
    log-std), ``run.eval_every`` 5.

    Attributes:
        max_macro_steps: episode length in macro-steps (``None``: the task's limit / H).
        critic_lr: Adam learning rate of the critic.
        lora_rank: JointLoRA rank (paper / OPD: 8).
        lora_alpha: JointLoRA alpha (``None``: the rank).
        init_adapters: a JointLoRA adapter file (as ``wamopd opd`` or ``ppo-student``
            saves it) that the PPO adapters start from instead of zero: PPO fine-tuning
            of a distilled student (distill-then-finetune). ``lora_rank`` /
            ``lora_alpha`` must match the file's. ``None``: fresh adapters.
        critic_hidden: MLP widths of the critic.
        eval_at_start: also evaluate before the first update (the released student, or
            the student with ``init_adapters``).

    Examples:
        >>> StudentPPOConfig(total_frames=3200, frames_per_batch=320).budgets(chunk=8)
        (3200, 40)
    """

    default_sections: ClassVar[dict[str, dict]] = {
        "update": {"gamma": 0.9, "gae_lambda": 0.95, "num_minibatches": 4, "lr": 1e-4},
        "run": {"eval_every": 5},
    }

    reward: str = "sparse"
    total_frames: int = 16_000
    frames_per_batch: int = 1_600
    seed: int = 0
    init_log_std: float = -1.6
    update: PPOUpdateConfig = dataclasses.field(
        default_factory=lambda: PPOUpdateConfig(**StudentPPOConfig.default_sections["update"])
    )
    run: PPORunConfig = dataclasses.field(
        default_factory=lambda: PPORunConfig(**StudentPPOConfig.default_sections["run"])
    )
    max_macro_steps: int | None = None
    critic_lr: float = 3e-4
    lora_rank: int = 8
    lora_alpha: float | None = None
    init_adapters: str | None = None
    critic_hidden: tuple[int, ...] = (256, 256)
    eval_at_start: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()
        n = type(self).__name__
        check_int(self.lora_rank, f"{n}.lora_rank", low=1)
        if self.max_macro_steps is not None:
            check_int(self.max_macro_steps, f"{n}.max_macro_steps", low=1)
        check_float(self.critic_lr, f"{n}.critic_lr", low=0.0, low_open=True)
        if self.lora_alpha is not None:
            check_float(self.lora_alpha, f"{n}.lora_alpha", low=0.0, low_open=True)
        check_bool(self.eval_at_start, f"{n}.eval_at_start")
        if self.init_adapters is not None:
            if not isinstance(self.init_adapters, (str, os.PathLike)) or not str(
                self.init_adapters
            ):
                raise TypeError(
                    f"{n}.init_adapters must be an adapter file path or None, "
                    f"got {self.init_adapters!r}"
                )
            self.init_adapters = str(self.init_adapters)
        self.critic_hidden = self._widths(self.critic_hidden, f"{n}.critic_hidden")

    def budgets(self, chunk: int, *, budget_unit: str = "env_steps") -> tuple[int, int]:
        """``(total env control steps, macro-steps per batch)`` for a student of chunk ``H``.

        Args:
            chunk: ``H``, control steps per macro-step.

        Keyword Args:
            budget_unit: ``"env_steps"`` (the unit of the fields; both must be multiples
                of ``H``) or ``"macro_steps"`` (reads them as macro-steps: their meaning
                before the two PPO runners were merged, kept for old callers).

        Examples:
            >>> StudentPPOConfig(total_frames=40, frames_per_batch=8).budgets(4, budget_unit="macro_steps")
            (160, 8)
            >>> StudentPPOConfig(total_frames=100, frames_per_batch=40).budgets(8)
            Traceback (most recent call last):
            ...
            ValueError: StudentPPOConfig.total_frames=100 counts env control steps and must be a multiple of the student's chunk H=8
        """
        check_int(chunk, "chunk", low=1)
        if budget_unit == "macro_steps":
            return self.total_frames * chunk, self.frames_per_batch
        if budget_unit != "env_steps":
            raise ValueError(
                f"budget_unit must be 'env_steps' or 'macro_steps', got {budget_unit!r}"
            )
        for name in ("total_frames", "frames_per_batch"):
            if getattr(self, name) % chunk:
                raise ValueError(
                    f"StudentPPOConfig.{name}={getattr(self, name)} counts env control steps and "
                    f"must be a multiple of the student's chunk H={chunk}"
                )
        return self.total_frames, self.frames_per_batch // chunk

"""OPDConfig: the whole OPD recipe as data (the paper's protocol is the default)."""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Literal

__all__ = ["JsonConfig", "OPDConfig", "beta_at"]

_MODES = ("fixed_package", "iterative")
_BETA = ("none", "constant", "linear", "exponential")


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
        """Write the config as JSON."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(self.to_dict(), indent=2))
        return path

    @classmethod
    def load(cls, path: str | Path):
        """Read a config written by :meth:`save` (errors name the file)."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"no {cls.__name__} at {path}")
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"{path} is not valid JSON: {err}") from err
        return cls.from_dict(data)


@dataclass
class OPDConfig(JsonConfig):
    """Configuration of an OPD run; JSON round-trips, so a run's config is data.

    Defaults reproduce the paper's protocol (DESIGN §4): 8 student trajectories, 160
    labelled macro-step contexts, rank-8 JointLoRA, AdamW lr 2e-5, batch 4, 3 epochs
    = 120 optimiser steps, losses weighted (1, 1, 0.2), checkpoint chosen on a
    screening split by (success, progress, calibration loss).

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
            evaluation seeds) used to select a checkpoint.
        calibration_trajectories: disjoint student trajectories whose labelled OPD loss
            is the third selection criterion (0 disables it).
        seed: every random choice of the run derives from it.
        logger: ``"csv"``, ``"tensorboard"`` or ``"wandb"``.
        grad_interaction_every: log the video/action gradient cosine every N steps.

    Examples:
        >>> cfg = OPDConfig()
        >>> cfg.optim_steps_per_epoch, cfg.total_optim_steps, cfg.macro_steps_per_trajectory
        (40, 120, 20)
        >>> OPDConfig.from_dict(cfg.to_dict()) == cfg
        True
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
    screening_seeds: tuple[int, ...] = field(default_factory=lambda: (900_000, 900_001, 900_002))
    screening_banks: tuple[int, ...] = (0,)
    calibration_trajectories: int = 2
    seed: int = 0
    logger: Literal["csv", "tensorboard", "wandb"] = "csv"
    grad_interaction_every: int = 10

    def __post_init__(self):
        if self.mode not in _MODES:
            raise ValueError(f"mode must be one of {_MODES}, got {self.mode!r}")
        if self.beta_schedule not in _BETA:
            raise ValueError(f"beta_schedule must be one of {_BETA}, got {self.beta_schedule!r}")
        for name in ("num_trajectories", "contexts", "epochs", "batch_size", "rounds"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.contexts < self.num_trajectories:
            raise ValueError(
                f"contexts ({self.contexts}) must be >= num_trajectories ({self.num_trajectories})"
            )
        if self.mode == "fixed_package" and self.rounds != 1:
            raise ValueError("rounds > 1 needs mode='iterative'")
        self.screening_seeds = tuple(int(s) for s in self.screening_seeds)
        self.screening_banks = tuple(int(b) for b in self.screening_banks)

    @property
    def macro_steps_per_trajectory(self) -> int:
        """Episode length (macro-steps) so that trajectories x length = contexts."""
        return self.contexts // self.num_trajectories

    @property
    def optim_steps_per_epoch(self) -> int:
        """One pass over a package of ``contexts`` at ``batch_size``."""
        return math.ceil(self.contexts / self.batch_size)

    @property
    def iterations(self) -> int:
        """Outer trainer iterations: epochs (fixed package) or rounds (iterative)."""
        return self.epochs if self.mode == "fixed_package" else self.rounds

    @property
    def total_optim_steps(self) -> int:
        """Optimiser steps of the whole run (without aggregation growth)."""
        per_round = self.optim_steps_per_epoch * self.epochs
        return per_round if self.mode == "fixed_package" else per_round * self.rounds

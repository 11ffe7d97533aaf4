"""OPDConfig: the whole OPD recipe as data (the paper's protocol is the default)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Literal

from torchrl_wamopd.trainers.config_tree import JsonConfig, SectionedConfig, sectioned
from torchrl_wamopd.trainers.opd_sections import (
    CONTEXT_SOURCES,
    OPDCollectConfig,
    OPDLabelConfig,
    OPDLoRAConfig,
    OPDLossConfig,
    OPDOptimConfig,
    OPDRunConfig,
    OPDScreeningConfig,
)
from torchrl_wamopd.utils.checks import check_choice, check_int, check_seed

__all__ = [
    "CONTEXT_SOURCES",
    "DEFAULT_RECIPE",
    "OPD_RECIPES",
    "JsonConfig",
    "OPDConfig",
    "beta_at",
    "extends_rounds",
    "opd_recipe",
    "recipe_trajectories",
    "resumable",
]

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


def extends_rounds(stored: OPDConfig, config: OPDConfig) -> bool:
    """Whether ``config`` is ``stored`` with more rounds, and rounds 1..stored.rounds of
    a fresh ``config`` run would be exactly those of the stored run (iterative mode, a
    beta schedule that ignores the round count).

    Examples:
        >>> a = OPDConfig(mode="iterative", rounds=3)
        >>> extends_rounds(a, replace(a, rounds=6)), extends_rounds(replace(a, rounds=6), a)
        (True, False)
        >>> extends_rounds(a, replace(a, rounds=6, optim={"lr": 1e-3}))
        False
        >>> lin = replace(a, collect={"beta_schedule": "linear"})
        >>> extends_rounds(lin, replace(lin, rounds=6))
        False
    """
    if config.mode != "iterative" or config.rounds <= stored.rounds:
        return False
    if config.collect.beta_schedule == "linear":  # beta of every round depends on the count
        return False
    return replace(stored, rounds=config.rounds) == config


def resumable(stored: OPDConfig, config: OPDConfig) -> bool:
    """Whether a run stored with ``stored`` may go on under ``config``: the same config, or
    the stored one with more rounds (:func:`extends_rounds`), up to the collector backend,
    which changes how contexts are collected, not which (``"local"`` and ``"ray"`` collect
    the same contexts bit for bit).

    Examples:
        >>> a = OPDConfig(mode="iterative", rounds=3)
        >>> ray = replace(a, collect={"collector_backend": "ray"})
        >>> resumable(a, ray), resumable(a, replace(ray, rounds=4)), resumable(ray, a)
        (True, True, True)
        >>> resumable(a, replace(ray, optim={"lr": 1e-3}))
        False
    """

    def how_not_what(c: OPDConfig) -> OPDConfig:
        return replace(c, collect=replace(c.collect, collector_backend="local"))

    old, new = how_not_what(stored), how_not_what(config)
    return old == new or extends_rounds(old, new)


@sectioned
@dataclass
class OPDConfig(SectionedConfig):
    """Configuration of an OPD run; JSON round-trips, so a run's config is data.

    Defaults reproduce the paper's protocol (DESIGN §4): 8 student trajectories, 160
    labelled macro-step contexts, rank-8 JointLoRA, AdamW lr 2e-5, batch 4, 3 epochs
    = 120 optimiser steps, losses weighted (1, 1, 0.2), checkpoint chosen on a
    screening split of 10 scenes x 2 banks by the predeclared disagreement-first rule.

    The fields are the run's shape (task, mode, package size, epochs, rounds, seed)
    and seven sections; a section is given as its dataclass or as a mapping of its
    fields, and the flat layout (every leaf at the top level, the layout before
    sections) is read by :meth:`from_dict` and the constructor's keywords.

    Attributes:
        task: ManiSkill task id.
        mode: ``"fixed_package"`` (the paper: collect once, train ``epochs`` epochs) or
            ``"iterative"`` (``rounds`` of fresh collection, labelling and ``epochs``
            epochs each).
        num_trajectories: student trajectories per package (or round).
        contexts: labelled macro-step contexts per package (or round); episodes are
            ``contexts // num_trajectories`` macro-steps long.
        epochs: epochs over the package (per round in iterative mode).
        rounds: rounds of the iterative mode.
        seed: every random choice of the run derives from it.
        optim: the optimiser (:class:`~torchrl_wamopd.trainers.opd_sections.OPDOptimConfig`).
        lora: the adapters (:class:`~torchrl_wamopd.trainers.opd_sections.OPDLoRAConfig`).
        loss: the OPD loss (:class:`~torchrl_wamopd.trainers.opd_sections.OPDLossConfig`).
        label: teacher labelling (:class:`~torchrl_wamopd.trainers.opd_sections.OPDLabelConfig`).
        collect: acting policy, DAgger mixing, aggregation, context source, backend
            (:class:`~torchrl_wamopd.trainers.opd_sections.OPDCollectConfig`).
        screening: the screening split and the checkpoint rule
            (:class:`~torchrl_wamopd.trainers.opd_sections.OPDScreeningConfig`).
        run: logging (:class:`~torchrl_wamopd.trainers.opd_sections.OPDRunConfig`).

    Examples:
        >>> cfg = OPDConfig()
        >>> cfg.optim_steps_per_epoch, cfg.total_optim_steps, cfg.macro_steps_per_trajectory
        (40, 120, 20)
        >>> OPDConfig.from_dict(cfg.to_dict()) == cfg
        True
        >>> OPDConfig(loss={"flow_coeff": -0.2})
        Traceback (most recent call last):
        ...
        ValueError: OPDConfig.loss.flow_coeff must be >= 0.0, got -0.2
        >>> OPDConfig.from_dict({"lr": 1e-3, "beta0": 0.3}) == OPDConfig(
        ...     optim={"lr": 1e-3}, collect={"beta0": 0.3})  # the flat layout
        True
    """

    sections = {
        "optim": OPDOptimConfig,
        "lora": OPDLoRAConfig,
        "loss": OPDLossConfig,
        "label": OPDLabelConfig,
        "collect": OPDCollectConfig,
        "screening": OPDScreeningConfig,
        "run": OPDRunConfig,
    }

    task: str = "PickCube-v1"
    mode: Literal["fixed_package", "iterative"] = "fixed_package"
    num_trajectories: int = 8
    contexts: int = 160
    epochs: int = 3
    rounds: int = 1
    seed: int = 0
    optim: OPDOptimConfig = field(default_factory=OPDOptimConfig)
    lora: OPDLoRAConfig = field(default_factory=OPDLoRAConfig)
    loss: OPDLossConfig = field(default_factory=OPDLossConfig)
    label: OPDLabelConfig = field(default_factory=OPDLabelConfig)
    collect: OPDCollectConfig = field(default_factory=OPDCollectConfig)
    screening: OPDScreeningConfig = field(default_factory=OPDScreeningConfig)
    run: OPDRunConfig = field(default_factory=OPDRunConfig)

    def __post_init__(self):
        self.coerce_sections()
        n = type(self).__name__
        if not isinstance(self.task, str) or not self.task:
            raise TypeError(f"{n}.task must be a non-empty task id, got {self.task!r}")
        check_choice(self.mode, f"{n}.mode", _MODES)
        for name in ("num_trajectories", "contexts", "epochs", "rounds"):
            setattr(self, name, check_int(getattr(self, name), f"{n}.{name}", low=1))
        if self.contexts < self.num_trajectories:
            raise ValueError(
                f"{n}.contexts ({self.contexts}) must be >= num_trajectories "
                f"({self.num_trajectories}): each trajectory needs a macro-step"
            )
        if self.mode == "fixed_package" and self.rounds != 1:
            raise ValueError(
                f"{n}.rounds = {self.rounds} > 1 needs mode='iterative' (fixed_package has 1)"
            )
        self.seed = check_seed(self.seed, f"{n}.seed")

    def resolved(self, student_noise_scale: float) -> OPDConfig:
        """A copy whose ``act_noise_scale=None`` is ``student_noise_scale`` (a float stays).

        Args:
            student_noise_scale: the release card's student deployment temperature
                (:meth:`~torchrl_wamopd.releases.Release.noise_scale` of ``"student"``).

        Examples:
            >>> OPDConfig(collect={"act_noise_scale": None}).resolved(0.4).collect.act_noise_scale
            0.4
            >>> OPDConfig().resolved(0.4).collect.act_noise_scale
            1.0
        """
        if self.collect.act_noise_scale is not None:
            return self
        return replace(
            self, collect=replace(self.collect, act_noise_scale=float(student_noise_scale))
        )

    @property
    def macro_steps_per_trajectory(self) -> int:
        """Episode length (macro-steps) so that trajectories x length = contexts."""
        return self.contexts // self.num_trajectories

    @property
    def screening_episode_steps(self) -> int:
        """Screening episode length: ``screening_macro_steps``, else the trajectory length."""
        return self.screening.screening_macro_steps or self.macro_steps_per_trajectory

    @property
    def optim_steps_per_epoch(self) -> int:
        """One pass over a package of ``contexts`` (times ``label_draws``) at ``batch_size``."""
        return math.ceil(self.contexts * self.label.label_draws / self.optim.batch_size)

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
#: and serve every task: one fixed package of 960 labelled macro-step contexts from 48
#: student trajectories, collected at the release card's student temperature
#: (``act_noise_scale=None``), 10 epochs over it at lr 3e-4, the action-only update
#: (``action_only=True``: the adapters learn from the action and flow-matching terms; the
#: student's plan is still predicted and still conditions its chunk), and the selection
#: rule picking among the trained epochs only (``selection_includes_start=False``): OPD
#: returns a student it trained, and whether that beats the released one is the held-out
#: evaluation's question. It was chosen over six iterative DAgger rounds of 160 contexts
#: by a screening rule declared before its runs (the repository's results document says
#: how; the iterative recipe is kept there as a config file). ``wamopd opd`` and ``wamopd
#: quickstart`` run it unless ``--recipe paper`` is given; ``OPDConfig()`` itself stays
#: the paper's recipe.
DEFAULT_RECIPE: dict = {
    "mode": "fixed_package",
    "contexts": 960,
    "num_trajectories": 48,
    "lr": 3e-4,
    "epochs": 10,
    "act_noise_scale": None,
    "action_only": True,
    "selection_includes_start": False,
}

#: The named OPD recipes: ``OPDConfig`` field overrides of its defaults. ``"default"``
#: is :data:`DEFAULT_RECIPE`; ``"paper"`` the paper's protocol (no override). Any other
#: setting is an ``OPDConfig`` JSON file read by ``--config``.
OPD_RECIPES: dict[str, dict] = {"default": DEFAULT_RECIPE, "paper": {}}


def recipe_trajectories(recipe: Mapping, contexts: int) -> int | None:
    """The trajectory count a recipe pins for ``contexts``, else ``None``.

    A recipe that sets ``num_trajectories`` keeps it while the run keeps the recipe's
    ``contexts`` (the default's 48 trajectories of 20 macro-steps, on every task's
    horizon, as its choice measured them); a recipe without one, or a run with other
    ``contexts``, gets whole episodes of the release's horizon
    (:func:`~torchrl_wamopd.workflows.opd_trajectories`).

    Examples:
        >>> recipe_trajectories(DEFAULT_RECIPE, 960), recipe_trajectories(DEFAULT_RECIPE, 40)
        (48, None)
        >>> recipe_trajectories({}, 160) is None
        True
    """
    own = int(recipe.get("contexts", OPDConfig.contexts))
    if "num_trajectories" not in recipe or int(contexts) != own:
        return None
    return int(recipe["num_trajectories"])


def opd_recipe(name: str, **overrides) -> OPDConfig:
    """The :class:`OPDConfig` of a named recipe (:data:`OPD_RECIPES`), with ``overrides``.

    Args:
        name: ``"default"`` or ``"paper"``.

    Keyword Args:
        **overrides: ``OPDConfig`` fields that replace the recipe's (flat leaf names,
            e.g. ``lr``, or sections).

    Raises:
        ValueError: ``name`` is not a named recipe.

    Examples:
        >>> opd_recipe("paper").total_optim_steps
        120
        >>> c = opd_recipe("default", task="PullCube-v1")
        >>> c.mode, c.contexts, c.epochs, c.total_optim_steps, c.collect.act_noise_scale
        ('fixed_package', 960, 10, 2400, None)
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
    return OPDConfig.from_dict({**OPD_RECIPES[name], **overrides})

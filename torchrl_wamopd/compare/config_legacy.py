"""Reading the flat comparison configs written before :class:`CompareConfig` had sections.

Those files mirrored OPD and PPO fields at the top level (``opd_contexts``, ``opd_lr``,
``iterative_*``, ``ppo_student_*``, ``ppo_frames_per_batch``, ...) and carry no
``schema``; :func:`nest_flat_fields` maps them into the sections, a missing field taking
its default, so an old record loads into the config that made it.

Examples:
    >>> d = nest_flat_fields({"opd_contexts": 8, "iterative_epochs": 2, "seed": 3,
    ...                       "ppo_frames_per_batch": 200})
    >>> d["opd"], d["train_seeds"], d["ppo_scratch"]
    ({'contexts': 8, 'epochs': 2}, [3], {'frames_per_batch': 200})
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from torchrl_wamopd.utils.checks import screening_seeds

__all__ = ["FLAT_FIELDS", "nest_flat_fields"]

#: flat field -> (section, field) of the sections.
_MOVED = {
    "opd_trajectories": ("opd", "num_trajectories"),
    "opd_contexts": ("opd", "contexts"),
    "opd_batch_size": ("opd", "batch_size"),
    "opd_lr": ("opd", "lr"),
    "opd_calibration_trajectories": ("opd", "calibration_trajectories"),
    "iterative_epochs": ("opd", "epochs"),
    "iterative_beta_schedule": ("opd", "beta_schedule"),
    "iterative_beta0": ("opd", "beta0"),
    "iterative_beta_decay": ("opd", "beta_decay"),
    "opd_epochs": ("training", "opd_fixed_epochs"),
    "wam_budgets": ("training", "wam_budgets"),
    "ppo_budgets": ("training", "ppo_budgets"),
    "ppo_points": ("training", "ppo_points"),
    "num_threads": ("training", "num_threads"),
    "ppo_student_reward": ("ppo_student", "reward"),
    "ppo_student_lr": ("ppo_student", "lr"),
    "ppo_frames": ("ppo_scratch", "total_frames"),
    "ppo_frames_per_batch": ("ppo_scratch", "frames_per_batch"),
    "ppo_num_minibatches": ("ppo_scratch", "num_minibatches"),
}
#: The flat fields an ``opd_recipe`` / ``opd_overrides`` replaced (they had to stay at
#: these defaults beside one).
_RECIPE_DEFAULTS = {"opd_contexts": 160, "opd_epochs": 3, "opd_batch_size": 4, "opd_lr": 2e-5,
                    "iterative_epochs": 1, "iterative_beta_schedule": "exponential",
                    "iterative_beta0": 0.5, "iterative_beta_decay": 0.5}  # fmt: skip
#: Every flat field of the old configs that is not a field any more.
FLAT_FIELDS = (*_MOVED, "opd_overrides", "opd_screen", "opd_screening_scenes", "seed")


def nest_flat_fields(data: Mapping[str, Any]) -> dict[str, Any]:
    """``data`` with the old flat fields moved into their sections (sections given win).

    Without a recipe, ``opd_epochs`` was ``opd_fixed``'s and ``iterative_epochs`` the
    rounds' epochs; with ``opd_recipe`` / ``opd_overrides`` both were the recipe's, and the
    overrides are the ``opd`` section's fields over it (``opd_overrides`` alone meant the
    ``"default"`` recipe). ``opd_screen=False`` is no screening seeds,
    ``opd_screening_scenes`` the first screening seeds, ``seed`` the one training seed.

    Raises:
        ValueError: a recipe beside non-default recipe fields (never a valid old config).
    """
    out = {k: v for k, v in data.items() if k not in FLAT_FIELDS}
    flat = {k: data[k] for k in FLAT_FIELDS if k in data}
    if not flat:
        return out
    sections: dict[str, dict] = {"opd": {}, "training": {}, "ppo_student": {}, "ppo_scratch": {}}
    overrides = flat.pop("opd_overrides", None)
    recipe = out.get("opd_recipe") is not None or overrides is not None
    if recipe:
        clash = [k for k, v in _RECIPE_DEFAULTS.items() if k in flat and flat[k] != v]
        if clash:
            raise ValueError(f"an opd_recipe / opd_overrides config with {clash} set")
        out.setdefault("opd_recipe", out.get("opd_recipe") or "default")
        sections["opd"].update(overrides or {})
        sections["training"]["opd_fixed_epochs"] = None  # the recipe's epochs
        for k in _RECIPE_DEFAULTS:
            flat.pop(k, None)
    screen, scenes = flat.pop("opd_screen", True), flat.pop("opd_screening_scenes", None)
    if not screen:
        sections["opd"].setdefault("screening_seeds", ())
    elif scenes is not None:
        sections["opd"].setdefault("screening_seeds", screening_seeds(scenes))
    if "seed" in flat:
        out.setdefault("train_seeds", [flat.pop("seed")])
    for key, value in flat.items():
        section, field = _MOVED[key]
        if key == "opd_trajectories" and value is None:
            continue  # whole episodes of the horizon, as a section without one does
        sections[section].setdefault(field, value)
    for name, fields in sections.items():
        given = out.get(name)
        if fields and (given is None or isinstance(given, Mapping)):
            out[name] = {**fields, **(given or {})}
    return out

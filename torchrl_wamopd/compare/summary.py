"""What a comparison adds to its record once every point ran.

Clopper-Pearson intervals, the exact McNemar test of every point against the
released student (one :class:`~torchrl_wamopd.evaluation.PairedResult` over all
points), the env steps each method needs to reach the released teacher, the
OPD / PPO-from-scratch ratios, and the pairing checks (same first observations,
same scenes for the state and WAM envs).

Examples:
    >>> from torchrl_wamopd.compare.summary import steps_to_reach
    >>> steps_to_reach([{"env_steps": 8, "success_rate": 1.0}], 0.5)["env_steps"]
    8
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from torchrl_wamopd.compare.config import METHODS
from torchrl_wamopd.utils.checks import check_float

if TYPE_CHECKING:
    from torchrl_wamopd.compare.runner import _Comparison

__all__ = ["scene_pairing_check", "seed_means", "steps_to_reach", "summarise"]


def steps_to_reach(points: Sequence[dict[str, Any]], target: float) -> dict[str, Any]:
    """The first (fewest env steps) point whose success rate is at or above ``target``.

    Args:
        points: dicts with ``"env_steps"`` and ``"success_rate"``.
        target: the success rate to reach (the released teacher's).

    Returns:
        ``{"reached": bool, "env_steps": int | None, "max_env_steps": int}``.

    Examples:
        >>> pts = [{"env_steps": 10, "success_rate": 0.1}, {"env_steps": 30, "success_rate": 0.3}]
        >>> steps_to_reach(pts, 0.25)
        {'reached': True, 'env_steps': 30, 'max_env_steps': 30}
        >>> steps_to_reach(pts, 0.5)["reached"]
        False

    Raises:
        TypeError, ValueError: ``target`` is not a success rate in [0, 1].
    """
    target = check_float(target, "steps_to_reach target (a success rate)", low=0.0, high=1.0)
    ordered = sorted(points, key=lambda p: p["env_steps"])
    top = int(ordered[-1]["env_steps"]) if ordered else 0
    for p in ordered:
        if p["success_rate"] >= target - 1e-12:
            return {"reached": True, "env_steps": int(p["env_steps"]), "max_env_steps": top}
    return {"reached": False, "env_steps": None, "max_env_steps": top}


def _ratio_text(opd: dict[str, Any], ppo: dict[str, Any]) -> tuple[float | None, str]:
    """OPD / PPO-from-scratch env steps to the teacher: a value, or a bound, in words."""
    if opd["reached"] and ppo["reached"]:
        r = opd["env_steps"] / max(ppo["env_steps"], 1)
        return r, f"{r:.3g}"
    if opd["reached"] and not ppo["reached"]:
        bound = opd["env_steps"] / max(ppo["max_env_steps"], 1)
        return (
            None,
            f"< {bound:.3g} (PPO from scratch did not reach it within {ppo['max_env_steps']})",
        )
    if not opd["reached"] and ppo["reached"]:
        bound = opd["max_env_steps"] / max(ppo["env_steps"], 1)
        return None, f"> {bound:.3g} (OPD did not reach it within {opd['max_env_steps']})"
    return None, "undefined (neither reached it)"


def scene_pairing_check(wam_env, state_env, seeds: Sequence[int]) -> dict[str, Any]:
    """Reset two env kinds on the same scene seeds and compare their simulator states.

    The state compared is ManiSkill's ``get_state_dict()`` without the controller
    (poses and velocities of every actor and articulation), which does not depend
    on the observation or control mode.

    Args:
        wam_env: an env whose reset takes ``seed=`` (e.g. :func:`make_wam_env`).
        state_env: another (e.g. a state-observation ``ManiSkillEnv``).
        seeds: scene seeds.

    Returns:
        ``{"seeds": n, "max_abs_diff": float, "equal": bool}`` (equal: every
        difference below 1e-5).
    """
    from mani_skill.utils import common

    def state(env, seed):
        env.reset(seed=int(seed))
        base = env
        while not hasattr(base, "unwrapped") or not hasattr(base.unwrapped, "get_state_dict"):
            base = base.base_env
        sd = dict(base.unwrapped.get_state_dict())
        sd.pop("controller", None)
        return common.flatten_state_dict(sd, use_torch=True).float().reshape(-1).cpu()

    worst = 0.0
    for s in seeds:
        a, b = state(wam_env, s), state(state_env, s)
        if a.shape != b.shape:
            return {"seeds": len(seeds), "max_abs_diff": math.inf, "equal": False}
        worst = max(worst, float((a - b).abs().max()) if a.numel() else 0.0)
    return {"seeds": len(seeds), "max_abs_diff": worst, "equal": worst < 1e-5}


def _check_pairing(cmp: _Comparison) -> dict[str, Any]:
    """First observations of every WAM point equal the released student's, unit by unit."""
    ref = {(u["seed"], str(u["bank"])): u["first_obs_sha256"]
           for u in cmp.record["references"]["released"]["units"]}  # fmt: skip
    broken = []
    for key, p in list(cmp.record["points"].items()) + list(cmp.record["references"].items()):
        if p.get("env") != "wam":
            continue
        for u in p["units"]:
            if ref.get((u["seed"], str(u["bank"]))) != u["first_obs_sha256"]:
                broken.append(f"{key} seed {u['seed']} bank {u['bank']}")
    if broken:
        raise ValueError(
            f"pairing broken: first observations differ from the released student's on {broken[:5]}"
        )
    state = [p for p in cmp.record["points"].values() if p.get("env") == "state"]
    out: dict[str, Any] = {"wam_first_obs_equal": True}
    if state:
        hashes = {}
        for p in state:
            for u in p["units"]:
                hashes.setdefault((u["seed"], str(u["bank"])), set()).add(u["first_obs_sha256"])
        out["state_first_obs_equal"] = all(len(h) == 1 for h in hashes.values())
        if "scene_check" not in cmp.record:
            wam_env, st_env = cmp.wam_env_fn()(), cmp.state_env_fn()()
            try:
                cmp.record["scene_check"] = scene_pairing_check(
                    wam_env, st_env, cmp.config.eval_seeds
                )
            finally:
                wam_env.close()
                st_env.close()
        out["scene_check"] = cmp.record["scene_check"]
        if not out["scene_check"]["equal"]:
            raise ValueError(f"state and WAM envs build different scenes: {out['scene_check']}")
    return out


def _paired_all(cmp: _Comparison):
    """One :class:`PairedResult` over the references and every point (reference: released)."""
    from torchrl_wamopd.evaluation import PairedResult

    entries = {**cmp.record["references"], **cmp.record["points"]}
    names = ["released", *[k for k in entries if k != "released"]]
    by_unit: dict[tuple, dict] = {}
    order = []
    for name in names:
        for u in entries[name]["units"]:
            uk = (u["seed"], str(u["bank"]))
            if uk not in by_unit:
                by_unit[uk] = {"task": cmp.config.task, "seed": u["seed"], "bank": u["bank"],
                               "outcomes": {}}  # fmt: skip
                order.append(uk)
            by_unit[uk]["outcomes"][name] = {
                f: u.get(f) for f in ("success", "progress", "macro_steps", "first_obs_sha256")
            }
    config = {
        "tasks": [cmp.config.task],
        "policies": names,
        "reference": "released",
        "seeds": cmp.config.eval_seeds,
        "banks": list(cmp.config.banks),
        "note": "joined from per-point paired evaluations (torchrl_wamopd.compare)",
    }
    return PairedResult(config, [by_unit[k] for k in order])


def seed_means(record: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Per ``method@budget`` of several training seeds: the seeds' mean against the released
    student (:func:`~torchrl_wamopd.evaluation.statistics.seed_mean_difference`, units
    paired by scene seed and bank, clustered by scene seed).

    Examples:
        >>> u = lambda s, k: {"seed": s, "bank": 0, "success": k}
        >>> rec = {"references": {"released": {"units": [u(1, 0), u(2, 0)]}}, "points": {
        ...     f"m@8/s{i}": {"method": "m", "budget": 8, "train_seed": i, "env_steps": 8,
        ...                   "units": [u(1, 1), u(2, i)]} for i in (0, 1)}}
        >>> r = seed_means(rec)["m@8"]
        >>> r["seeds"], r["difference"], r["mean_other"]
        (2, 0.75, 0.75)
    """
    from torchrl_wamopd.evaluation.statistics import seed_mean_difference

    ref_units = record["references"]["released"]["units"]
    order = [(u["seed"], str(u["bank"])) for u in ref_units]
    groups: dict[str, list[dict]] = {}
    for key, p in record["points"].items():
        if "/s" in key:
            groups.setdefault(key.split("/s")[0], []).append(p)
    out = {}
    for key, pts in sorted(groups.items()):
        runs = []
        for p in pts:
            by_unit = {(u["seed"], str(u["bank"])): bool(u["success"]) for u in p["units"]}
            runs.append([by_unit[k] for k in order])
        ref = [bool(u["success"]) for u in ref_units]
        stats = seed_mean_difference(ref, runs, clusters=[k[0] for k in order])
        out[key] = {"method": pts[0]["method"], "budget": pts[0]["budget"], "seeds": len(pts),
                    "train_seeds": sorted(p["train_seed"] for p in pts),
                    "env_steps": sum(p["env_steps"] for p in pts) / len(pts), **stats}  # fmt: skip
    return out


def summarise(cmp: _Comparison) -> None:
    """Add CIs, McNemar vs released, env steps to the teacher and the OPD / PPO ratios."""
    from torchrl_wamopd.evaluation import clopper_pearson

    rec = cmp.record
    paired = _paired_all(cmp)
    paired.to_json(cmp.out / "paired_all.json")
    for name, p in {**rec["references"], **rec["points"]}.items():
        p["ci_low"], p["ci_high"] = clopper_pearson(p["successes"], p["n_units"])
        if name != "released":
            comp = paired.compare(name)
            p["vs_released"] = {
                k: comp[k]
                for k in (
                    "difference",
                    "discordant_better",
                    "discordant_worse",
                    "mcnemar_p",
                    "ci_low",
                    "ci_high",
                )  # fmt: skip
            }
    teacher = rec["references"]["teacher"]["success_rate"]
    released = rec["references"]["released"]["success_rate"]
    reach = {}
    for m in METHODS:
        pts = [p for p in rec["points"].values() if p["method"] == m]
        if pts:
            reach[m] = steps_to_reach(pts, teacher)
    ratios = {}
    if "ppo_scratch" in reach:
        for m in ("opd_fixed", "opd_iterative"):
            if m in reach:
                value, text = _ratio_text(reach[m], reach["ppo_scratch"])
                ratios[f"{m}/ppo_scratch"] = {"value": value, "text": text}
    rec["teacher_success_rate"] = teacher
    rec["released_success_rate"] = released
    rec["steps_to_teacher"] = reach
    rec["ratios"] = ratios
    rec["pairing"] = _check_pairing(cmp)
    means = seed_means(rec)
    if means:
        rec["seed_means"] = means

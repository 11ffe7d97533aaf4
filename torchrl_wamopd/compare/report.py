"""The Markdown report and the plot of a comparison record (``compare.md``, ``compare.png``).

Examples:
    >>> from torchrl_wamopd.compare.report import LABELS
    >>> LABELS["opd_fixed"]
    'OPD, fixed package'
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from torchrl_wamopd.compare.config import METHODS
from torchrl_wamopd.utils.io import atomic_write_text

__all__ = ["LABELS", "print_summary", "write_compare_report"]

#: How the report names the methods and the two reference lines.
LABELS = {
    "teacher": "teacher (released)",
    "released": "student (released)",
    "opd_fixed": "OPD, fixed package",
    "opd_iterative": "OPD, iterative",
    "opd_action_only": "OPD, iterative, action loss only",
    "opd_joint": "OPD, iterative, joint video + action loss",
    "off_policy_teacher": "off-policy distillation, teacher roll-outs",
    "off_policy_demos": "off-policy distillation, demonstrations",
    "distill_then_finetune": "OPD then PPO post-training (distill-then-finetune)",
    "ppo_student": "PPO post-training of the student",
    "ppo_scratch": "PPO from scratch (state obs)",
}


def _reach_text(r: dict[str, Any]) -> str:
    if r["reached"]:
        return f"{r['env_steps']:,} env steps"
    return f"not reached within {r['max_env_steps']:,}"


def write_compare_report(record: dict[str, Any], out_dir: str | Path) -> dict[str, Path]:
    """Write ``compare.md`` and ``compare.png`` from a :func:`run_comparison` record.

    Args:
        record: the ``compare.json`` content (after the summary step).
        out_dir: where to write.

    Returns:
        ``{"markdown": path, "plot": path}``.

    Examples:
        >>> import tempfile
        >>> unit = lambda s: {"seed": 0, "bank": 0, "success": s}
        >>> ref = lambda k: {"successes": k, "n_units": 1, "success_rate": float(k),
        ...                  "ci_low": 0.0, "ci_high": 1.0, "env_steps": 0, "units": [unit(k)]}
        >>> rec = {"config": {"task": "T", "num_seeds": 1, "banks": [0]},
        ...        "references": {"teacher": ref(1), "released": ref(0)},
        ...        "points": {"ppo_scratch@100": {"method": "ppo_scratch", "budget": 100,
        ...            "env_steps": 100, "env_steps_train": 100, "env_steps_selection": 0,
        ...            "train_wall_s": 1.0, "eval_wall_s": 1.0, **ref(1),
        ...            "vs_released": {"difference": 1.0, "mcnemar_p": 1.0}}},
        ...        "steps_to_teacher": {"ppo_scratch": {"reached": True, "env_steps": 100,
        ...                                             "max_env_steps": 100}},
        ...        "ratios": {}, "method_wall_s": {"ppo_scratch": 2.0}}
        >>> sorted(write_compare_report(rec, tempfile.mkdtemp()))
        ['markdown', 'plot']
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = record["config"]
    refs, points = record["references"], record["points"]
    n_units = refs["released"]["n_units"]
    lines = [
        f"# OPD vs PPO at matched env-step budgets: {cfg['task']}",
        "",
        f"Held-out units: {n_units} ({cfg['num_seeds']} scene seeds x {len(cfg['banks'])} noise "
        "banks), exact pairing; one env step = one ManiSkill control step (a macro-step of "
        "chunk H counts H)." + _horizon_text(record),
        "",
        "| method | budget (train env steps) | env steps used (train + selection) | success | "
        "95% CI (Clopper-Pearson) | vs released: diff | McNemar p | train wall |",
        "|---|---|---|---|---|---|---|---|",
    ]

    def row(name: str, p: dict[str, Any], budget: str, used: str, wall: str) -> str:
        vs = p.get("vs_released")
        diff = "-" if vs is None else f"{100 * vs['difference']:+.1f} pp"
        pval = "-" if vs is None else f"{vs['mcnemar_p']:.3g}"
        return (
            f"| {name} | {budget} | {used} | {100 * p['success_rate']:.1f}% "
            f"({p['successes']}/{p['n_units']}) | [{100 * p['ci_low']:.1f}, "
            f"{100 * p['ci_high']:.1f}]% | {diff} | {pval} | {wall} |"
        )

    lines.append(row(LABELS["teacher"], refs["teacher"], "reference", "-", "-"))
    lines.append(row(LABELS["released"], refs["released"], "reference", "-", "-"))
    ordered = sorted(points.values(), key=lambda p: (METHODS.index(p["method"]), p["budget"]))
    for p in ordered:
        used = f"{p['env_steps']:,}"
        if p.get("env_steps_selection"):
            used = f"{p['env_steps']:,} ({p['env_steps_train']:,} + {p['env_steps_selection']:,})"
        name = LABELS[p["method"]]
        if len(cfg.get("train_seeds") or [0]) > 1:
            name += f" (seed {p['train_seed']})"
        lines.append(row(name, p, f"{p['budget']:,}", used, f"{p['train_wall_s']:.0f} s"))
    lines += _seed_mean_lines(record)
    teacher = refs["teacher"]["success_rate"]
    lines += [
        "",
        f"Env steps each method needs to reach the released teacher's success "
        f"({100 * teacher:.1f}%; first evaluated budget at or above it):",
        "",
    ]
    for m, r in record.get("steps_to_teacher", {}).items():
        lines.append(f"- {LABELS[m]}: {_reach_text(r)}")
    if refs["released"]["success_rate"] >= teacher:
        lines.append(
            "- note: the released student already matches the teacher on these units, so "
            "'reaching the teacher' says little here"
        )
    for name, r in record.get("ratios", {}).items():
        lines.append(f"- ratio {name.replace('/', ' / ')} (env steps to the teacher): {r['text']}")
    walls = record.get("method_wall_s", {})
    if walls:
        lines += ["", "Wall time per method (training + evaluation, this machine): " + ", ".join(
            f"{LABELS[m]} {w:.0f} s" for m, w in walls.items()
        )]  # fmt: skip
    release = record.get("release")
    if release:
        lines += ["", f"Release: {release.get('path') or 'packaged ' + release['task']}."]
    runs = [r for r in record.get("invocations", []) if r.get("points_run")]
    if runs:
        lines += ["", "Made by (wall time, points run):", ""]
        lines += [f"    {r['command'] or '(run_comparison)'}  # {r['wall_s']:.0f} s, "
                  f"{r['points_run']} points" for r in runs]  # fmt: skip
    pairing = record.get("pairing", {})
    if pairing:
        lines += ["", f"Pairing checks: {json.dumps(pairing)}"]
    lines += [
        "",
        "OPD env steps include its calibration and screening (checkpoint selection) roll-outs; "
        "PPO runs are evaluated at their last checkpoint of each budget, without selection. "
        "PPO from scratch acts on state observations with the same control-step horizon; its "
        "noise banks repeat one deterministic episode.",
    ]
    md = out / "compare.md"
    atomic_write_text(md, "\n".join(lines) + "\n")
    png = _plot_curves(record, out / "compare.png")
    return {"markdown": md, "plot": png}


def _horizon_text(record: dict[str, Any]) -> str:
    res, h = record.get("resolved_config"), record.get("chunk")
    if not res or not h:
        return ""
    from torchrl_wamopd.compare.config import OPD_RECIPES, CompareConfig

    resolved = CompareConfig.from_dict(res)  # (a record of the flat layout loads too)
    t, opd, recipe = int(resolved.max_macro_steps), resolved.opd, ""
    if resolved.opd_recipe:
        fields = {**OPD_RECIPES[resolved.opd_recipe]}
        given = CompareConfig.from_dict(record["config"]).opd.flat_dict()
        base = CompareConfig(task=resolved.task, opd_recipe=resolved.opd_recipe).opd.flat_dict()
        over = {k: v for k, v in given.items() if base[k] != v}
        fields.update(over)
        own = ("mode", "rounds", "contexts", "num_trajectories", "lr", "task", "seed")
        shown = ", ".join(f"{k} {v}" for k, v in fields.items() if k not in own)
        name = f"`{resolved.opd_recipe}`" + (" with overrides" if over else "")
        recipe = f" Recipe {name}: {shown}; rounds from the budgets."
    return (
        f" Episodes: {t} macro-steps = {t * h} control steps (H = {h}) for every policy. "
        f"OPD: {opd.contexts} contexts from {opd.num_trajectories} trajectories per "
        f"package / round, lr {opd.optim.lr:g}.{recipe}"
    )


def _seed_mean_lines(record: dict[str, Any]) -> list[str]:
    """The seed-mean table (several training seeds only; see ``summary.seed_means``)."""
    means = record.get("seed_means") or {}
    if not means:
        return []
    lines = [
        "",
        "Mean over training seeds against the released student (per unit: the seeds' mean "
        "outcome; sign-flip p over scene seeds, 95% scene-cluster bootstrap CI):",
        "",
        "| method | budget | seeds | mean success | vs released: diff | 95% CI | sign-flip p |",
        "|---|---|---|---|---|---|---|",
    ]
    for m in sorted(means.values(), key=lambda r: (METHODS.index(r["method"]), r["budget"])):
        lines.append(
            f"| {LABELS[m['method']]} | {m['budget']:,} | {m['seeds']} | "
            f"{100 * m['mean_other']:.1f}% | {100 * m['difference']:+.1f} pp | "
            f"[{100 * m['ci_low']:+.1f}, {100 * m['ci_high']:+.1f}] pp | {m['sign_flip_p']:.3g} |"
        )
    return lines


def _plot_curves(record: dict[str, Any], path: Path) -> Path:
    from torchrl_wamopd.evaluation.plots import _pyplot, save_figure

    plt = _pyplot()
    refs, points = record["references"], record["points"]
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    xs_all = [p["env_steps"] for p in points.values()] or [1]
    colors = {"opd_fixed": "C0", "opd_iterative": "C2", "opd_action_only": "C6", "opd_joint": "C8",
              "off_policy_teacher": "C4", "off_policy_demos": "C5",
              "distill_then_finetune": "C7", "ppo_student": "C3", "ppo_scratch": "C1"}  # fmt: skip
    markers = {"opd_fixed": "*", "opd_iterative": "o", "opd_action_only": "P", "opd_joint": "p",
               "off_policy_teacher": "D", "off_policy_demos": "v", "distill_then_finetune": "X",
               "ppo_student": "s", "ppo_scratch": "^"}  # fmt: skip
    means = record.get("seed_means") or {}
    if means:  # several training seeds: the seed mean per budget (env steps: their mean)
        points = {k: {**v, "success_rate": v["mean_other"], "ci_low": v["mean_other"],
                      "ci_high": v["mean_other"]} for k, v in means.items()}  # fmt: skip
    for m in METHODS:
        pts = sorted((p for p in points.values() if p["method"] == m), key=lambda p: p["env_steps"])
        if not pts:
            continue
        x = [max(p["env_steps"], 1) for p in pts]
        y = [100 * p["success_rate"] for p in pts]
        lo = [100 * (p["success_rate"] - p["ci_low"]) for p in pts]
        hi = [100 * (p["ci_high"] - p["success_rate"]) for p in pts]
        ax.errorbar(x, y, yerr=[lo, hi], color=colors[m], marker=markers[m],
                    ms=10 if m == "opd_fixed" else 6, capsize=3, lw=1.5, elinewidth=1,
                    alpha=0.85, label=LABELS[m])  # fmt: skip
    for name, style in (("teacher", "--"), ("released", ":")):
        r = refs[name]
        ax.axhline(100 * r["success_rate"], color="k", ls=style, lw=1.2,
                   label=f"{LABELS[name]} ({100 * r['success_rate']:.0f}%)")  # fmt: skip
    ax.set_xscale("log")
    ax.set_xlim(min(xs_all) / 1.5, max(xs_all) * 1.5)
    ax.set_ylim(-5, 105)
    ax.set_xlabel("env steps (ManiSkill control steps)")
    ax.set_ylabel("held-out success (%)")
    n = refs["released"]["n_units"]
    ax.set_title(f"{record['config']['task']}: success vs env steps ({n} paired units, 95% CIs)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    return save_figure(fig, path)


def print_summary(record: dict[str, Any], out_dir: str | Path) -> None:
    """Print the Markdown report written by :func:`write_compare_report` and its paths.

    Args:
        record: the :func:`~torchrl_wamopd.compare.run_comparison` record (unused
            beyond the call's signature: the report already holds it).
        out_dir: the folder with ``compare.md``.

    Examples:
        >>> import tempfile
        >>> from pathlib import Path
        >>> d = Path(tempfile.mkdtemp())
        >>> _ = (d / "compare.md").write_text("# table")
        >>> print_summary({}, d)  # doctest: +ELLIPSIS
        # table
        report: .../compare.md, .../compare.json, .../compare.png
    """
    out = Path(out_dir)
    print((out / "compare.md").read_text())
    print(f"report: {out / 'compare.md'}, {out / 'compare.json'}, {out / 'compare.png'}")

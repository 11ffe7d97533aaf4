"""PROTOCOL.md's rule and tables, from the six ``compare.json`` files of ``run.sh``.

Usage:
    .venv/bin/python experiments/PushCube-v1/compare_default/summarise.py \
        --runs runs/compare_pushcube_default --out-dir experiments/PushCube-v1/compare_default

Writes ``summary.{md,json,png}`` in ``--out-dir``. Reads nothing but the compare records:
the teacher's and the released student's per-unit outcomes must be the same in all six.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from torchrl_wamopd.compare import steps_to_reach
from torchrl_wamopd.evaluation import mcnemar_exact, seed_mean_difference
from torchrl_wamopd.utils import read_json

SEEDS = (0, 1, 2)
TARGET_RATIO = 0.05
PPO_MAX = 160_000


def _units(p: dict) -> list[bool]:
    return [
        bool(u["success"]) for u in sorted(p["units"], key=lambda u: (u["seed"], str(u["bank"])))
    ]


def _scenes(p: dict) -> list[int]:
    return [u["seed"] for u in sorted(p["units"], key=lambda u: (u["seed"], str(u["bank"])))]


def _load(runs: Path) -> tuple[dict, dict]:
    recs = {f"{m}_s{s}": read_json(runs / f"{m}_s{s}" / "compare.json", what="compare record")
            for m in ("opd", "ppo") for s in SEEDS}  # fmt: skip
    refs = recs["opd_s0"]["references"]
    for name, rec in recs.items():
        for r in ("teacher", "released"):
            if _units(rec["references"][r]) != _units(refs[r]):
                raise SystemExit(f"{name}: the {r}'s per-unit outcomes differ from opd_s0's")
    return recs, refs


def _method(recs: dict, prefix: str, method: str) -> list[dict]:
    """Per budget: each seed's point, and the seed means."""
    budgets = sorted({p["budget"] for p in recs[f"{prefix}_s0"]["points"].values()})
    rows = []
    for b in budgets:
        pts = [recs[f"{prefix}_s{s}"]["points"][f"{method}@{b}"] for s in SEEDS]
        rows.append({
            "budget": b, "points": pts,
            "success_rate": sum(p["success_rate"] for p in pts) / len(pts),
            "env_steps": sum(p["env_steps"] for p in pts) / len(pts),
            "env_steps_train": sum(p["env_steps_train"] for p in pts) / len(pts),
        })  # fmt: skip
    return rows


def _versus(row: dict, ref: dict) -> dict:
    r = seed_mean_difference(_units(ref), [_units(p) for p in row["points"]],
                             clusters=_scenes(ref), seed=0)  # fmt: skip
    return {
        **r,
        "per_seed_mcnemar_p": [mcnemar_exact(_units(ref), _units(p)) for p in row["points"]],
    }


def _diff(v: dict) -> str:
    return (f"{100 * v['difference']:+.1f} pp (p {v['sign_flip_p']:.2g}, "
            f"[{100 * v['ci_low']:+.1f}, {100 * v['ci_high']:+.1f}])")  # fmt: skip


def _reach(rows: list[dict], target: float, key: str = "env_steps") -> dict:
    return steps_to_reach([{"env_steps": r[key], "success_rate": r["success_rate"]} for r in rows],
                          target)  # fmt: skip


def _plot(opd: list[dict], ppo: list[dict], t: float, r: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from torchrl_wamopd.evaluation import save_figure

    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    for rows, colour, label in (
        (opd, "tab:blue", "OPD long_iter"),
        (ppo, "tab:red", "PPO from scratch"),
    ):
        for i in range(len(SEEDS)):
            ax.plot([x["points"][i]["env_steps"] for x in rows],
                    [100 * x["points"][i]["success_rate"] for x in rows],
                    color=colour, alpha=0.3, lw=1, marker=".")  # fmt: skip
        ax.plot([x["env_steps"] for x in rows], [100 * x["success_rate"] for x in rows],
                color=colour, lw=2.5, marker="o", label=f"{label}, mean of 3 seeds")  # fmt: skip
    ax.plot([x["env_steps_train"] for x in opd], [100 * x["success_rate"] for x in opd],
            color="tab:blue", lw=1.5, ls="--", label="OPD, training env steps only")  # fmt: skip
    ax.axhline(100 * t, color="k", ls="-", lw=1, label=f"teacher {100 * t:.1f} %")
    ax.axhline(100 * r, color="grey", ls=":", lw=1.5, label=f"released student {100 * r:.1f} %")
    ax.set_xscale("log")
    ax.set_xlabel("env steps (ManiSkill control steps; OPD incl. calibration + screening)")
    ax.set_ylabel("held-out success, 160 units (%)")
    ax.set_title("PushCube-v1: OPD (default recipe) vs PPO from scratch, 3 training seeds each")
    ax.legend(fontsize=7, loc="lower left")
    ax.grid(alpha=0.3)
    save_figure(fig, path)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", required=True, type=Path)
    ap.add_argument("--out-dir", required=True, type=Path)
    a = ap.parse_args(argv)
    recs, refs = _load(a.runs)
    n = refs["teacher"]["n_units"]
    t, r = refs["teacher"]["success_rate"], refs["released"]["success_rate"]
    opd, ppo = _method(recs, "opd", "opd_iterative"), _method(recs, "ppo", "ppo_scratch")
    for row in opd + ppo:
        row["vs_released"], row["vs_teacher"] = (
            _versus(row, refs["released"]),
            _versus(row, refs["teacher"]),
        )
    reach_opd, reach_ppo = _reach(opd, t), _reach(ppo, t)
    if reach_opd["reached"] and reach_ppo["reached"]:
        ratio = reach_opd["env_steps"] / reach_ppo["env_steps"]
        verdict = f"ratio {ratio:.3g}: target {'met' if ratio <= TARGET_RATIO else 'not met'}"
    elif reach_opd["reached"]:
        ratio = reach_opd["env_steps"] / PPO_MAX
        verdict = f"ratio < {ratio:.3g} (PPO did not reach T): target {'met' if ratio <= TARGET_RATIO else 'not met'}"
    else:
        ratio = None
        verdict = (
            f"OPD did not reach T within {reach_opd['max_env_steps']} env steps: target not met"
        )
    per_seed = {
        f"{m}_s{s}": steps_to_reach([{"env_steps": row["points"][i]["env_steps"],
                                      "success_rate": row["points"][i]["success_rate"]}
                                     for row in rows], t)
        for m, rows in (("opd", opd), ("ppo", ppo)) for i, s in enumerate(SEEDS)
    }  # fmt: skip
    lines = [
        "# PushCube-v1: OPD's default recipe (`long_iter`) vs PPO from scratch, in env steps",
        "",
        f"Units: {n} held-out (scenes 1000000–1000079 × banks 0, 1). Teacher {refs['teacher']['successes']}/{n} "
        f"(T = {100 * t:.1f} %), released student {refs['released']['successes']}/{n} ({100 * r:.1f} %). "
        "Training seeds 0, 1, 2 for each method. Mean rows: the seeds' mean; p: sign-flip over scenes; "
        "CI: scene-bootstrap 95 %. Per-seed p: exact McNemar.",
        "",
        "## OPD (`wamopd compare --opd-recipe default`)",
        "",
        "| rounds | env steps, mean (training only) | seed 0 | seed 1 | seed 2 | mean | vs released | vs teacher |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in opd:
        cells = [f"{p['successes']}/{n} (it. {p['selected_iteration']})" for p in row["points"]]
        lines.append(
            f"| {row['budget'] // 1280} | {row['env_steps']:,.0f} ({row['env_steps_train']:,.0f}) | "
            + " | ".join(cells)
            + f" | {100 * row['success_rate']:.1f} % | {_diff(row['vs_released'])} | {_diff(row['vs_teacher'])} |"
        )
    lines += ["", "(it. = the selected iteration; 0 is the released student.)", "",
              "Per seed, exact McNemar p against the released student / the teacher:", "",
              "| rounds | seed 0 | seed 1 | seed 2 |", "|---|---|---|---|"]  # fmt: skip
    for row in opd:
        ps = zip(
            row["vs_released"]["per_seed_mcnemar_p"],
            row["vs_teacher"]["per_seed_mcnemar_p"],
            strict=True,
        )
        lines.append(
            f"| {row['budget'] // 1280} | " + " | ".join(f"{x:.2g} / {y:.2g}" for x, y in ps) + " |"
        )
    lines += ["", "## PPO from scratch (state observations)", "",
              "| env steps | seed 0 | seed 1 | seed 2 | mean | vs teacher |", "|---|---|---|---|---|---|"]  # fmt: skip
    for row in ppo:
        cells = [f"{p['successes']}/{n}" for p in row["points"]]
        lines.append(f"| {row['budget']:,} | " + " | ".join(cells)
                     + f" | {100 * row['success_rate']:.1f} % | {_diff(row['vs_teacher'])} |")  # fmt: skip
    lines += ["", "## Matched env steps (descriptive)", "",
              "Each OPD budget beside PPO's first budget with at least as many env steps "
              "(OPD's mean, screening included); the difference is OPD's seed mean minus "
              "PPO's, per unit.", "",
              "| OPD rounds (env steps) | OPD mean | PPO budget | PPO mean | OPD − PPO |",
              "|---|---|---|---|---|"]  # fmt: skip
    matched = []
    for row in opd:
        q = next((x for x in ppo if x["budget"] >= row["env_steps"]), None)
        if q is None:
            continue
        d = seed_mean_difference([_units(p) for p in q["points"]], [_units(p) for p in row["points"]],
                                 clusters=_scenes(refs["teacher"]), seed=0)  # fmt: skip
        matched.append({"opd_budget": row["budget"], "ppo_budget": q["budget"], **d})
        lines.append(f"| {row['budget'] // 1280} ({row['env_steps']:,.0f}) | {100 * row['success_rate']:.1f} % | "
                     f"{q['budget']:,} | {100 * q['success_rate']:.1f} % | {_diff(d)} |")  # fmt: skip
    fmt = lambda x: "not reached" if not x["reached"] else f"{x['env_steps']:,}"  # noqa: E731
    lines += [
        "", "## The rule (PROTOCOL.md)", "",
        f"- OPD, mean of 3 seeds, first budget ≥ T: {fmt(reach_opd)} (largest: {reach_opd['max_env_steps']:,}).",
        f"- PPO from scratch, mean of 3 seeds: {fmt(reach_ppo)} (largest: {reach_ppo['max_env_steps']:,}).",
        f"- **{verdict}** (the target: ≤ {TARGET_RATIO}).",
        "", "Descriptive: each seed's own first budget ≥ T:", "",
    ]  # fmt: skip
    lines += [f"- {k}: {fmt(v)}" for k, v in per_seed.items()]
    reach_train = _reach(opd, t, key="env_steps_train")
    lines += ["", f"- OPD on training env steps only (no screening roll-outs): {fmt(reach_train)}."]
    out = {"units": n, "teacher": t, "released": r, "opd": opd, "ppo": ppo,
           "reach": {"opd": reach_opd, "ppo": reach_ppo, "opd_train_only": reach_train, "per_seed": per_seed},
           "ratio": ratio, "verdict": verdict, "matched_env_steps": matched}  # fmt: skip
    for row in opd + ppo:
        row["points"] = [{k: v for k, v in p.items() if k != "units"} for p in row["points"]]
    a.out_dir.mkdir(parents=True, exist_ok=True)
    (a.out_dir / "summary.json").write_text(json.dumps(out, indent=1, default=str))
    (a.out_dir / "summary.md").write_text("\n".join(lines) + "\n")
    _plot(opd, ppo, t, r, a.out_dir / "summary.png")
    print("\n".join(lines))
    return out


if __name__ == "__main__":
    main()

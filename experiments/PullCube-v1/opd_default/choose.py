"""Apply PROTOCOL.md's recipe rule to the finished runs under runs/opd_default/.

Usage: .venv/bin/python experiments/PullCube-v1/opd_default/choose.py
           [--runs DIR ...] [--candidates A B ...] [--out-dir DIR]
           [--rule disagreement|success --incumbent NAME --margin M]
Writes choice.json and choice.md next to this file (or in --out-dir). Each candidate's
runs are read from the first --runs folder that has them.

Rules: ``disagreement`` (this protocol's): the lowest mean selected-checkpoint action
disagreement wins, candidates within 5 % of it ordered by mean screening success.
``success`` (../../DrawSVG-v1/recipe_choice/PROTOCOL.md): a challenger wins only if its
mean screening success is at least MARGIN above the incumbent's (the best such one, a
tie broken by the lower mean screening disagreement); otherwise the incumbent stays.
"""

import argparse
import json
import statistics
from pathlib import Path

HERE = Path(__file__).parent
RUNS = HERE.parents[2] / "runs" / "opd_default"
CANDIDATES = ["paper", "scaled", "scaled_shared", "scaled_action", "scaled_iter"]
BAND = 0.05


def main(argv=None) -> dict:
    p = argparse.ArgumentParser()
    p.add_argument("--runs", nargs="+", default=[str(RUNS)])
    p.add_argument("--candidates", nargs="+", default=CANDIDATES)
    p.add_argument("--out-dir", default=str(HERE))
    p.add_argument("--rule", choices=("disagreement", "success"), default="disagreement")
    p.add_argument("--incumbent", help="--rule success: the candidate that stays unless beaten")
    p.add_argument("--margin", type=float, default=0.05, help="--rule success: in success units")
    a = p.parse_args(argv)
    candidates, out_dir = a.candidates, Path(a.out_dir)
    if a.rule == "success" and a.incumbent not in candidates:
        raise SystemExit(f"--rule success needs --incumbent, one of {candidates}")
    per = {}
    for c in candidates:
        for s in (0, 1, 2):
            run = next(
                (Path(r) / f"{c}_s{s}" for r in a.runs if (Path(r) / f"{c}_s{s}").exists()), None
            )
            f = run / "selected" / "selection.json" if run else None
            if run and (run / ".done").exists() and f.exists():
                sel = json.loads(f.read_text())
                per.setdefault(c, {})[s] = sel
    seeds = sorted(set.intersection(*(set(per.get(c, {})) for c in candidates)))
    if not seeds:
        raise SystemExit("no training seed is complete for every candidate yet")
    rows, before = [], None
    for c in candidates:
        sels = [per[c][s] for s in seeds]
        before = before or sels[0]["before"]
        d = [x["selected"]["action_disagreement"] for x in sels]
        p = [x["selected"]["plan_disagreement"] for x in sels]
        succ = [x["selected"]["success"] for x in sels]
        rows.append(
            {
                "candidate": c,
                "seeds": seeds,
                "selected_iteration": [x["selected"]["iteration"] for x in sels],
                "action_disagreement": d,
                "mean_action_disagreement": statistics.mean(d),
                "plan_disagreement": p,
                "screening_success": succ,
                "mean_screening_success": statistics.mean(succ),
                "wall_s": [x["selected"]["wall_s"] for x in sels],
                # the start on this candidate's own yardstick (its disagreement noise)
                "start_action_disagreement": sels[0]["before"]["action_disagreement"],
            }
        )
    if a.rule == "success":
        inc = next(r for r in rows if r["candidate"] == a.incumbent)
        bar = inc["mean_screening_success"] + a.margin - 1e-9
        tied = [r for r in rows if r is inc or r["mean_screening_success"] >= bar]
        winner = max(
            tied,
            key=lambda r: (
                r is not inc,
                r["mean_screening_success"],
                -r["mean_action_disagreement"],
            ),
        )["candidate"]
    else:
        best = min(r["mean_action_disagreement"] for r in rows)
        tied = [r for r in rows if r["mean_action_disagreement"] <= best * (1 + BAND)]
        order = sorted(
            tied, key=lambda r: (-r["mean_screening_success"], r["mean_action_disagreement"])
        )
        winner = order[0]["candidate"]
    out = {"rule": a.rule, "seeds": seeds, "before": {k: before[k] for k in ("action_disagreement",
           "plan_disagreement", "success")}, "rows": rows,
           "tied": [r["candidate"] for r in tied], "winner": winner}  # fmt: skip
    (out_dir / "choice.json").write_text(json.dumps(out, indent=1))
    b = out["before"]
    lines = [
        f"Training seeds used: {seeds}. Released student on the same screening units: action "
        f"disagreement {b['action_disagreement']:.4f}, plan {b['plan_disagreement']:.4f}, "
        f"success {100 * b['success']:.0f} % (20 units).",
        "",
        "| candidate | selected iteration per seed | action disagreement per seed | mean | vs released "
        "(its own yardstick) "
        "| screening success per seed (20 units) | mean |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['candidate']} | {r['selected_iteration']} | "
            + ", ".join(f"{x:.4f}" for x in r["action_disagreement"])
            + f" | {r['mean_action_disagreement']:.4f} | "
            f"{r['mean_action_disagreement'] / r['start_action_disagreement']:.2f}x | "
            + ", ".join(f"{100 * x:.0f} %" for x in r["screening_success"])
            + f" | {100 * r['mean_screening_success']:.1f} % |"
        )
    if a.rule == "success":
        lines += [
            "",
            f"Rule: a challenger needs mean screening success >= {a.incumbent}'s "
            f"+ {100 * a.margin:g} pp; at or above it: {out['tied']}. Winner: **{winner}**.",
        ]
    else:
        lines += ["", f"Tie band (5 % of the lowest mean): {out['tied']}. Winner: **{winner}**."]
    (out_dir / "choice.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return out


if __name__ == "__main__":
    main()

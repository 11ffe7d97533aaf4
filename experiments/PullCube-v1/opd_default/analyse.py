"""Tables of PROTOCOL.md's held-out evaluation: per training seed, and their mean.

Usage:
    .venv/bin/python experiments/PullCube-v1/opd_default/analyse.py NEW/paired.json \
        --recipe scaled_iter [--teacher-from OLD/paired.json] --out FILE.json

With ``--teacher-from``, the teacher's per-unit outcomes come from an earlier run on
the same units and machine; they are used only if the released student's per-unit
outcomes (success, macro-steps, first-observation hash) match that run's exactly.
"""

import argparse
import json
import re
from pathlib import Path

from torchrl_wamopd.evaluation import PairedResult, seed_mean_difference


def _key(u):
    return (u["task"], u["seed"], str(u["bank"]))


def _same(a, b):
    return all(a[k] == b[k] for k in ("success", "macro_steps", "first_obs_sha256"))


def main(argv=None) -> dict:
    p = argparse.ArgumentParser()
    p.add_argument("paired")
    p.add_argument("--recipe", required=True)
    p.add_argument("--teacher-from")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    res = PairedResult.from_json(a.paired)
    units = res.units
    n = len(units)
    names = [q for q in res.policies if re.fullmatch(re.escape(a.recipe) + r"_s\d+", q)]
    teacher_note = "evaluated in this run"
    if "teacher" in res.policies:
        t_succ = sum(res.outcomes("teacher"))
        if "teacher" in res.config.get("cached", []):
            teacher_note = "from the outcome cache (same units, this machine)"
    else:
        old = {_key(u): u for u in PairedResult.from_json(a.teacher_from).units}
        bad = [k for k in map(_key, units) if k not in old
               or not _same(old[k]["outcomes"]["released"],
                            next(u for u in units if _key(u) == k)["outcomes"]["released"])]  # fmt: skip
        if bad:
            raise SystemExit(f"released outcomes differ from {a.teacher_from} on {bad[:5]}...")
        t_succ = sum(bool(old[_key(u)]["outcomes"]["teacher"]["success"]) for u in units)
        teacher_note = f"reused from {a.teacher_from} (released matched on all {n} units)"
    r_succ = sum(res.outcomes("released"))
    gap = (t_succ - r_succ) / n
    rows = []
    for q in names:
        c = res.compare(q, reference="released")
        rec = c["difference"] / gap if gap > 0 else None
        rows.append({"policy": q, "success": sum(res.outcomes(q)), "units": n,
                     "difference_pp": 100 * c["difference"], "won": c["discordant_better"],
                     "lost": c["discordant_worse"], "mcnemar_p": c["mcnemar_p"],
                     "ci_pp": [100 * c["ci_low"], 100 * c["ci_high"]], "gap_recovery": rec})  # fmt: skip
    mean_diff = seed_mean_difference(
        res.outcomes("released"), [res.outcomes(q) for q in names],
        clusters=[u["seed"] for u in units], seed=0,
    )  # fmt: skip
    mean = mean_diff["difference"]
    out = {
        "units": n, "teacher": t_succ, "released": r_succ, "teacher_source": teacher_note,
        "rows": rows, "mean_difference_pp": 100 * mean,
        "mean_ci_pp": [100 * mean_diff["ci_low"], 100 * mean_diff["ci_high"]],
        "mean_sign_flip_p": mean_diff["sign_flip_p"],
        "mean_gap_recovery": mean / gap if gap > 0 else None,
    }  # fmt: skip
    Path(a.out).write_text(json.dumps(out, indent=1))
    print(f"units {n}; teacher {t_succ}/{n} ({teacher_note}); released {r_succ}/{n}")
    print(
        "| policy | success | vs released | won / lost | exact McNemar p | 95 % CI | gap recovery |"
    )
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        rec = "n/a" if r["gap_recovery"] is None else f"{100 * r['gap_recovery']:.0f} %"
        print(f"| {r['policy']} | {r['success']}/{n} | {r['difference_pp']:+.1f} pp | "
              f"{r['won']} / {r['lost']} | {r['mcnemar_p']:.3g} | "
              f"[{r['ci_pp'][0]:+.1f}, {r['ci_pp'][1]:+.1f}] | {rec} |")  # fmt: skip
    rec = out["mean_gap_recovery"]
    print(f"| mean of {len(names)} seeds | {100 * (r_succ / n + mean):.1f} % | "
          f"{100 * mean:+.1f} pp | | {out['mean_sign_flip_p']:.3g} (sign-flip over scenes) | "
          f"[{out['mean_ci_pp'][0]:+.1f}, {out['mean_ci_pp'][1]:+.1f}] | "
          f"{'n/a' if rec is None else f'{100 * rec:.0f} %'} |")  # fmt: skip
    return out


if __name__ == "__main__":
    main()

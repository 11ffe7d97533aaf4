"""Parts G and H's rules (PROTOCOL.md): Part F's setting on fresh seeds and on PullCube-v1.

Usage (repository root):
    .venv/bin/python experiments/PushCube-v1/screen_free/confirm.py g \
        runs/screen_free/heldout_act_g/paired.json --runs runs/screen_free \
        --host runs/screen_free/heldout/paired.json --pool runs/screen_free/heldout_act/paired.json
    .venv/bin/python experiments/PushCube-v1/screen_free/confirm.py h \
        runs/screen_free/pull_heldout_act/paired.json --runs runs/screen_free \
        --host runs/screen_free/pull_heldout/paired.json --twins runs/screen_free/pull_heldout/paired.json

``--host``: an earlier file of this host whose units, teacher and released outcomes must repeat.
G: ``--pool`` (Part F's file) gives the descriptive six-seed mean. H: ``--twins`` (Part D's
file) gives Part D's students at 0.4 (per seed) and the released student at 0.4.
Writes part_{g,h}.{md,json} next to this file (or in ``--out-dir``).
"""

import argparse
import json
from pathlib import Path

from analyse import (
    HERE,
    PPO_LOWER_BOUND,
    add_six_seeds,
    load_checked,
    mean_line,
    pair_stats,
    write_part,
)

from torchrl_wamopd.evaluation import PairedResult, seed_mean_difference

SEEDS = {"g": (6, 7, 8), "h": (0, 1, 2)}
PREFIX = {"g": "", "h": "pullcube_"}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser()
    p.add_argument("part", choices=("g", "h"))
    p.add_argument("heldout")
    p.add_argument("--runs", required=True)
    p.add_argument("--host", required=True)
    p.add_argument("--pool", default=None)
    p.add_argument("--twins", default=None)
    p.add_argument("--out-dir", default=str(HERE), help="where part_<part>.* go")
    a = p.parse_args(argv)
    res = load_checked(a.heldout, a.host)
    units = res.units
    clusters, n, seeds = [u["seed"] for u in units], len(units), SEEDS[a.part]
    cool = [res.outcomes(f"long_iter_act_s{k}@0.4") for k in seeds]
    refs = {"released": res.outcomes("released"), "teacher": res.outcomes("teacher")}
    twins = None
    if a.twins:
        tw = PairedResult.from_json(a.twins)
        refs["released@0.4"] = tw.outcomes("released@0.4")
        twins = [tw.outcomes(f"long_iter_s{k}@0.4") for k in seeds]
    out = {"units": n, "seeds": {}, "references": {k: sum(v) for k, v in refs.items()}}
    lines = ["references: " + ", ".join(f"{k} {v}/{n}" for k, v in out["references"].items())]
    for i, (k, c) in enumerate(zip(seeds, cool)):
        run = Path(a.runs) / f"{PREFIX[a.part]}long_iter_act_s{k}" / "selected"
        entry = json.loads((run / "selection.json").read_text())["selected"]
        row = {"successes": sum(c), "iteration": entry["iteration"],
               "env_steps": entry["env_steps"] + entry["screen_env_steps"],
               "released": pair_stats(refs["released"], c, clusters)}  # fmt: skip
        line = (f"seed {k} (iteration {row['iteration']}, {row['env_steps']} env steps): "
                f"{sum(c)}/{n} at 0.4; vs released {100 * row['released']['difference']:+.1f} pp, "
                f"exact McNemar p={row['released']['mcnemar_p']:.3g}")  # fmt: skip
        if twins is not None:
            row["twin"] = pair_stats(twins[i], c, clusters)
            line += (f"; vs Part D's twin ({sum(twins[i])}) {100 * row['twin']['difference']:+.1f}"
                     f" pp, p={row['twin']['mcnemar_p']:.3g}")  # fmt: skip
        out["seeds"][k] = row
        lines.append(line)
    for ref, r in [*refs.items(), *([("Part D's twins", twins)] if twins else [])]:
        m = seed_mean_difference(r, cool, clusters=clusters, seed=0)
        out[f"mean_vs_{ref}"] = m
        lines.append(mean_line(ref, m))
    total, need = sum(map(sum, cool)), 3 * sum(refs["teacher"])
    steps = sum(r["env_steps"] for r in out["seeds"].values()) / 3
    out.update(total=total, needed=need, reaches_teacher=total >= need, mean_env_steps=steps)
    verdict = "reaches" if total >= need else "does not reach"
    lines.append(f"rule: {total} of {3 * n} at 0.4 (seed mean {100 * total / (3 * n):.1f} %) "
                 f"against {need} needed -> {verdict} the teacher")  # fmt: skip
    if total >= need:
        out["ratio_upper_bound"] = steps / PPO_LOWER_BOUND
        lines.append(f"env steps {steps:.0f} against PPO's > {PPO_LOWER_BOUND} (PushCube-v1): "
                     f"ratio < {steps / PPO_LOWER_BOUND:.4f}")  # fmt: skip
    if a.pool:
        pool = PairedResult.from_json(a.pool)
        six = [pool.outcomes(f"long_iter_act_s{k}@0.4") for k in (3, 4, 5)] + cool
        add_six_seeds(out, lines, refs, six, clusters)
    write_part(a.part, out, lines, a.out_dir)
    return out


if __name__ == "__main__":
    main()

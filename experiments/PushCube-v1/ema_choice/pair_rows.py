"""PROTOCOL.md's descriptive comparisons from the held-out run's paired.json.

Usage: .venv/bin/python experiments/PushCube-v1/ema_choice/pair_rows.py \
           runs/opd_push_ema/heldout/paired.json [--round16 docs/results/pushcube_recipe_choice/paired.json]
           [--challenger long_iter_ema --out-dir DIR] [--incumbent long_iter]

Prints (and writes CHALLENGER_vs_long_iter.{md,json} in --out-dir, default this folder;
ema_vs_long_iter.* for long_iter_ema): each seed's challenger against long_iter's
checkpoint of the same seed, the mean of three against
the mean of three and against the teacher, and whether long_iter's per-unit outcomes
equal round 16's. A file without long_iter's rows gets the teacher comparison only
(CHALLENGER_vs_teacher.*). ``--incumbent`` pairs against another recipe's rows
(CHALLENGER_vs_INCUMBENT.*); ``--round16`` then names the earlier run whose teacher,
released and incumbent outcomes must repeat (../exact_cool/ uses ../temperature/'s).
"""

import argparse
import json
from pathlib import Path

from torchrl_wamopd.evaluation import PairedResult, seed_mean_difference

HERE = Path(__file__).parent
SEEDS = (0, 1, 2)


def _pp(x):
    return f"{100 * x:+.1f} pp"


def main(argv=None) -> dict:
    p = argparse.ArgumentParser()
    p.add_argument("paired")
    p.add_argument("--round16", default="docs/results/pushcube_recipe_choice/paired.json")
    p.add_argument("--challenger", default="long_iter_ema")
    p.add_argument("--incumbent", default="long_iter")
    p.add_argument("--out-dir", default=str(HERE))
    p.add_argument("--seeds", type=int, nargs="+", default=list(SEEDS), help="training seeds")
    a = p.parse_args(argv)
    seeds = tuple(a.seeds)
    ch, inc = a.challenger, a.incumbent
    earlier = "round 16's" if inc == "long_iter" else f"the run in {Path(a.round16).parent}"
    res = PairedResult.from_json(a.paired)
    units = res.units
    n, clusters = len(units), [u["seed"] for u in units]
    lines, out = [], {"units": n, "seeds": {}}
    old = {(u["seed"], str(u["bank"])): u["outcomes"] for u in json.load(open(a.round16))["units"]}
    keys = ("success", "macro_steps", "first_obs_sha256")
    incumbent = [f"{inc}_s{s}" for s in seeds]
    paired_with_incumbent = all(q in res.policies for q in incumbent)  # else: vs teacher only
    for name in ("teacher", "released", *(incumbent if paired_with_incumbent else ())):
        same = all(
            all(u["outcomes"][name][k] == old[(u["seed"], str(u["bank"]))][name][k] for k in keys)
            for u in units
        )
        out[f"{name}_equals_round16"] = same
        lines.append(f"{name}: {sum(res.outcomes(name))}/{n}; per unit equal to {earlier}: {same}")
    for s in seeds if paired_with_incumbent else ():
        c = res.compare(f"{ch}_s{s}", reference=f"{inc}_s{s}")
        out["seeds"][s] = {k: c[k] for k in ("difference", "discordant_better", "discordant_worse",
                                             "mcnemar_p", "ci_low", "ci_high")}  # fmt: skip
        lines.append(
            f"seed {s}: {inc} {sum(res.outcomes(f'{inc}_s{s}'))}/{n}, {ch} "
            f"{sum(res.outcomes(f'{ch}_s{s}'))}/{n}, {_pp(c['difference'])}, won/lost "
            f"{c['discordant_better']}/{c['discordant_worse']}, exact McNemar p={c['mcnemar_p']:.3g}, "
            f"95 % CI [{100 * c['ci_low']:+.1f}, {100 * c['ci_high']:+.1f}] pp"
        )
    challenger = [res.outcomes(f"{ch}_s{s}") for s in seeds]
    for ref in (inc, "teacher") if paired_with_incumbent else ("teacher",):
        refs = [res.outcomes(f"{inc}_s{s}") for s in seeds] if ref == inc else (
            res.outcomes("teacher"))  # fmt: skip
        m = seed_mean_difference(refs, challenger, clusters=clusters, seed=0)
        out[f"mean_vs_{ref}"] = m
        lines.append(
            f"mean of {len(seeds)} seeds vs {ref}{f' (mean of {len(seeds)} seeds)' if ref == inc else ''}: "
            f"{ch} {100 * m['mean_other']:.1f} %, {_pp(m['difference'])}, sign-flip "
            f"p={m['sign_flip_p']:.3g}, 95 % CI [{100 * m['ci_low']:+.1f}, {100 * m['ci_high']:+.1f}] pp"
        )
    text = "\n".join(lines)
    print(text)
    stem = "ema" if ch == "long_iter_ema" else ch
    stem += f"_vs_{inc}" if paired_with_incumbent else "_vs_teacher"
    (Path(a.out_dir) / f"{stem}.md").write_text(text + "\n")
    (Path(a.out_dir) / f"{stem}.json").write_text(json.dumps(out, indent=1) + "\n")
    return out


if __name__ == "__main__":
    main()

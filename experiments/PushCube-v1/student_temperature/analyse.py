"""Part B's tables (PROTOCOL.md) from the held-out run and ../temperature/'s scale-1 rows.

Usage: .venv/bin/python experiments/PushCube-v1/student_temperature/analyse.py \
           runs/student_temperature/heldout/paired.json \
           docs/results/pushcube_temperature/heldout/paired.json

Checks that both files hold the same units with identical teacher and released outcomes,
then writes part_b.{md,json} next to this file (or in ``--out-dir``).
"""

import argparse
import json
from pathlib import Path

from torchrl_wamopd.evaluation import (
    PairedResult,
    discordant_counts,
    mcnemar_exact,
    paired_bootstrap_ci,
    seed_mean_difference,
)

HERE = Path(__file__).parent
SEEDS = (0, 1, 2)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser()
    p.add_argument("cool", help="held-out paired.json of the students at s_st")
    p.add_argument("scale1", help="../temperature/'s held-out paired.json (long_iter_s*)")
    p.add_argument("--out-dir", default=str(HERE), help="where part_b.* go")
    a = p.parse_args(argv)
    new, old = PairedResult.from_json(a.cool), PairedResult.from_json(a.scale1)
    units = new.units
    if [(u["seed"], u["bank"]) for u in units] != [(u["seed"], u["bank"]) for u in old.units]:
        raise SystemExit("the two files hold different units")
    for ref in ("teacher", "released"):
        if new.outcomes(ref) != old.outcomes(ref):
            raise SystemExit(f"{ref}'s outcomes differ between the two files")
    s_st = json.loads((HERE / "choice.json").read_text())["s_star"]
    clusters, n = [u["seed"] for u in units], len(units)
    cool = [new.outcomes(f"long_iter_s{s}@{s_st:g}") for s in SEEDS]
    warm = [old.outcomes(f"long_iter_s{s}") for s in SEEDS]
    out, lines = {"s_star": s_st, "units": n, "seeds": {}}, []
    for s, c, w in zip(SEEDS, cool, warm):
        row = {"successes": sum(c), "scale1_successes": sum(w)}
        for ref, r in (("released", new.outcomes("released")), ("scale1", w)):
            better, worse = discordant_counts(r, c)
            lo, hi = paired_bootstrap_ci(r, c, clusters=clusters, seed=0)
            row[ref] = {"difference": (sum(c) - sum(r)) / n, "discordant_better": better,
                        "discordant_worse": worse, "mcnemar_p": mcnemar_exact(r, c),
                        "ci_low": lo, "ci_high": hi}  # fmt: skip
        out["seeds"][s] = row
        lines.append(
            f"seed {s}: {sum(c)}/{n} at {s_st:g} ({sum(w)} at 1); vs released "
            f"{100 * row['released']['difference']:+.1f} pp, p={row['released']['mcnemar_p']:.3g}; "
            f"vs scale 1 {100 * row['scale1']['difference']:+.1f} pp "
            f"({row['scale1']['discordant_better']}/{row['scale1']['discordant_worse']}), "
            f"p={row['scale1']['mcnemar_p']:.3g}, 95 % CI [{100 * row['scale1']['ci_low']:+.1f}, "
            f"{100 * row['scale1']['ci_high']:+.1f}] pp"
        )
    for ref, r in (("released", new.outcomes("released")), ("teacher", new.outcomes("teacher")),
                   ("scale1", warm)):  # fmt: skip
        m = seed_mean_difference(r, cool, clusters=clusters, seed=0)
        out[f"mean_vs_{ref}"] = m
        lines.append(
            f"mean of 3 seeds vs {ref}: {100 * m['mean_other']:.1f} %, "
            f"{100 * m['difference']:+.1f} pp, sign-flip p={m['sign_flip_p']:.3g}, "
            f"95 % CI [{100 * m['ci_low']:+.1f}, {100 * m['ci_high']:+.1f}] pp"
        )
    teacher = sum(new.outcomes("teacher")) / n
    mean = sum(map(sum, cool)) / (len(SEEDS) * n)
    out["reaches_teacher"] = mean >= teacher
    lines.append(f"rule: seed mean {100 * mean:.1f} % vs teacher {100 * teacher:.1f} % -> "
                 f"{'reaches' if mean >= teacher else 'does not reach'} the teacher")  # fmt: skip
    text = "\n".join(lines)
    print(text)
    (Path(a.out_dir) / "part_b.md").write_text(text + "\n")
    (Path(a.out_dir) / "part_b.json").write_text(json.dumps(out, indent=1) + "\n")
    return out


if __name__ == "__main__":
    main()

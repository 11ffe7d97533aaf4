"""Descriptive: each training seed of one recipe against the same seed of another.

The two recipes were evaluated in different runs (``heldout.py`` reports), on the same
held-out units. The script first checks that the two reports cover the same units and
that their teacher and released outcomes agree unit by unit (the same host behaviour),
then joins the reference recipe's outcomes to the other report, so that
``PairedResult.compare`` pairs them with that report's own bootstrap settings.

Usage: .venv/bin/python experiments/PullCube-v1/opd_default/pair_reports.py \\
           REFERENCE_REPORT REFERENCE_RECIPE REPORT RECIPE [--labels A B]
e.g. docs/results/drawsvg_shared_iter/paired.json shared_iter \\
     docs/results/drawsvg_shared_exact/paired.json shared_exact
"""

import argparse

from torchrl_wamopd.evaluation import PairedResult

SEEDS = (0, 1, 2)


def pair(ref_path, ref_recipe: str, path, recipe: str, labels=None) -> list[str]:
    """Print (and return) the per-unit identity checks and one paired row per training seed."""
    ref_label, label = labels or (ref_recipe, recipe)
    old, new = PairedResult.from_json(ref_path), PairedResult.from_json(path)
    key = {(u["seed"], u["bank"]): u for u in old.units}
    if sorted(key) != sorted((u["seed"], u["bank"]) for u in new.units):
        raise SystemExit(f"{ref_path} and {path} do not cover the same units")
    lines = []
    for p in ("teacher", "released"):
        same = all(
            key[u["seed"], u["bank"]]["outcomes"][p][f] == u["outcomes"][p][f]
            for u in new.units
            for f in ("success", "first_obs_sha256")
        )
        lines.append(f"{p} identical per unit: {same}")
    refs = [f"{ref_recipe}_s{s}" for s in SEEDS]
    both = PairedResult(
        {**new.config, "policies": new.policies + refs},
        [
            {**u, "outcomes": {**u["outcomes"], **{q: key[u["seed"], u["bank"]]["outcomes"][q]
                                                  for q in refs}}}
            for u in new.units
        ],
    )  # fmt: skip
    for s in SEEDS:
        c = both.compare(f"{recipe}_s{s}", reference=f"{ref_recipe}_s{s}")
        n = c["n_units"]
        lines.append(
            f"seed {s}: {ref_label} {round(c['reference_rate'] * n)}/{n}, "
            f"{label} {round(c['rate'] * n)}/{n}, {100 * c['difference']:+.1f} pp, "
            f"won/lost {c['discordant_better']}/{c['discordant_worse']}, "
            f"exact McNemar p={c['mcnemar_p']:.3g}, "
            f"95 % CI [{100 * c['ci_low']:+.1f}, {100 * c['ci_high']:+.1f}] pp"
        )
    print("\n".join(lines))
    return lines


def main(argv=None) -> list[str]:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("reference_report")
    p.add_argument("reference_recipe")
    p.add_argument("report")
    p.add_argument("recipe")
    p.add_argument("--labels", nargs=2, help="how the two are named in the rows")
    a = p.parse_args(argv)
    return pair(a.reference_report, a.reference_recipe, a.report, a.recipe, a.labels)


if __name__ == "__main__":
    main()

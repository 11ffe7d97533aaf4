"""PROTOCOL.md's descriptive six-seed mean (training seeds 0-5 of long_iter_e6r8).

Usage: .venv/bin/python experiments/PushCube-v1/epochs_confirm/six_seeds.py \
           runs/opd_push_e6r8/heldout/paired.json runs/opd_push_e6r8_confirm/heldout/paired.json \
           [--recipe long_iter_e6r8] [--out DIR]
Checks that both files hold the same units with identical teacher and released outcomes,
then writes six_seeds.json in --out (default: next to this file). Also used by
../temperature_confirm/ with --recipe long_iter_cool.
"""

import argparse
import json
from pathlib import Path

from torchrl_wamopd.evaluation import PairedResult, seed_mean_difference


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser()
    ap.add_argument("seeds_0_2")
    ap.add_argument("seeds_3_5")
    ap.add_argument("--recipe", default="long_iter_e6r8")
    ap.add_argument("--out", default=str(Path(__file__).parent))
    args = ap.parse_args(argv)
    a, b = (PairedResult.from_json(f) for f in (args.seeds_0_2, args.seeds_3_5))
    ua, ub = a.units, b.units
    if [(u["seed"], u["bank"]) for u in ua] != [(u["seed"], u["bank"]) for u in ub]:
        raise SystemExit("the two files hold different units")
    for ref in ("teacher", "released"):
        if a.outcomes(ref) != b.outcomes(ref):
            raise SystemExit(f"{ref}'s outcomes differ between the two files")
    others = [a.outcomes(f"{args.recipe}_s{s}") for s in (0, 1, 2)]
    others += [b.outcomes(f"{args.recipe}_s{s}") for s in (3, 4, 5)]
    out = {}
    for ref in ("released", "teacher"):
        m = seed_mean_difference(a.outcomes(ref), others, clusters=[u["seed"] for u in ua], seed=0)
        out[ref] = m
        print(
            f"six seeds (0-5) vs {ref}: mean {100 * m['mean_other']:.1f} %, "
            f"{100 * m['difference']:+.1f} pp, sign-flip p={m['sign_flip_p']:.3g}, "
            f"95 % CI [{100 * m['ci_low']:+.1f}, {100 * m['ci_high']:+.1f}] pp"
        )
    print("per seed:", [sum(o) for o in others])
    (Path(args.out) / "six_seeds.json").write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()

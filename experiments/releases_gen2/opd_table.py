"""The OPD_PROTOCOL.md table of one task from its `wamopd eval` folder (paired.json).

.venv/bin/python experiments/releases_gen2/opd_table.py runs/gen2/eval_PushCube-v1
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

from torchrl_wamopd.evaluation.result import PairedResult
from torchrl_wamopd.evaluation.statistics import seed_mean_difference


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("eval_dir", type=Path)
    p.add_argument("--prefix", default="opd_s", help="names of the OPD seeds' policies")
    args = p.parse_args(argv)
    result = PairedResult.from_json((args.eval_dir / "paired.json").read_text())
    names = [n for n in result.policies if re.fullmatch(re.escape(args.prefix) + r"\d+", n)]
    rates = {n: result.success_rate(n) for n in result.policies}
    per_seed = {n: result.compare(n) for n in names + ["teacher"]}
    outcome = {n: [bool(x) for x in result.outcomes(n, "success")] for n in result.policies}
    clusters = [u["seed"] for u in result.units]
    mean = seed_mean_difference(outcome["released"], [outcome[n] for n in names],
                                clusters=clusters, num_resamples=10_000, seed=0)  # fmt: skip
    gap = rates["teacher"] - rates["released"]
    out = {
        "units": len(result.units),
        "success": rates,
        "per_seed_vs_released": per_seed,
        "mean_vs_released": mean,
        "gap_recovery": mean["difference"] / gap if gap > 0 else None,
        "target_met": bool(
            mean["sign_flip_p"] < 0.05 and gap > 0 and mean["difference"] / gap >= 0.5
        ),
    }
    (args.eval_dir / "opd_table.json").write_text(json.dumps(out, indent=2))
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()

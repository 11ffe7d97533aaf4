"""Part A's rule (PROTOCOL.md): the deployment scale with the most student successes.

Usage: .venv/bin/python experiments/PushCube-v1/screen_free/choose.py \
           runs/screen_free/screening/paired.json \
           --earlier experiments/PushCube-v1/student_temperature/choice.json \
           --out experiments/PushCube-v1/screen_free/choice.json
"""

import argparse
import json

from torchrl_wamopd.evaluation import PairedResult

SCALES = ("1", "0.8", "0.6", "0.4")  # largest first: a tie keeps the larger scale


def choose(totals: dict[str, int]) -> dict:
    """``totals``: successes summed over the three students, by scale -> the choice.

    Examples:
        >>> choose({"1": 321, "0.8": 336, "0.6": 350, "0.4": 350})["s_dep"]
        0.6
        >>> choose({"1": 321, "0.8": 336, "0.6": 350, "0.4": 351})["s_dep"]
        0.4
    """
    best = max(SCALES, key=lambda sc: (totals[sc], -SCALES.index(sc)))
    return {"s_dep": float(best), "totals": {sc: totals[sc] for sc in SCALES}}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser()
    p.add_argument("paired", help="this folder's screening run (students at 0.4)")
    p.add_argument("--earlier", required=True, help="round 23's choice.json (1, 0.8, 0.6)")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    earlier = json.load(open(a.earlier))
    res = PairedResult.from_json(a.paired)
    wins = {n: sum(bool(x) for x in res.outcomes(n)) for n in res.policies}
    totals = {sc: earlier["totals"][sc] for sc in ("1", "0.8", "0.6")}
    totals["0.4"] = sum(wins[f"long_iter_s{s}@0.4"] for s in range(3))
    choice = {**choose(totals), "successes": wins}
    with open(a.out, "w") as f:
        json.dump(choice, f, indent=2)
    print(json.dumps(choice, indent=2))
    return choice


if __name__ == "__main__":
    main()

"""Part A's rule (PROTOCOL.md): does a cooler teacher have >= 8 more successes of 160?

Usage: .venv/bin/python experiments/PushCube-v1/temperature/decide.py RUN/paired.json \
           --out experiments/PushCube-v1/temperature/choice.json
"""

import argparse
import json

from torchrl_wamopd.evaluation import PairedResult

MARGIN = 8  # successes of 160 units (5 pp)


def decide(successes: dict[str, int]) -> dict:
    """``successes`` by policy name -> the rule's answer (``s_star`` and ``run_part_b``).

    Examples:
        >>> decide({"teacher_s1": 100, "teacher_s0.5": 108, "teacher_s0": 108})["s_star"]
        0.5
        >>> decide({"teacher_s1": 100, "teacher_s0.5": 107, "teacher_s0": 90})["run_part_b"]
        False
    """
    base = successes["teacher_s1"]
    half, zero = successes["teacher_s0.5"], successes["teacher_s0"]
    s_star, best = (0.5, half) if half >= zero else (0.0, zero)
    return {"s_star": s_star, "gain": best - base, "margin": MARGIN,
            "run_part_b": best - base >= MARGIN, "successes": successes}  # fmt: skip


def main(argv=None) -> dict:
    p = argparse.ArgumentParser()
    p.add_argument("paired")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    res = PairedResult.from_json(a.paired)
    succ = {n: sum(bool(x) for x in res.outcomes(n)) for n in res.policies}
    choice = decide(succ)
    with open(a.out, "w") as f:
        json.dump(choice, f, indent=2)
    print(json.dumps(choice, indent=2))
    return choice


if __name__ == "__main__":
    main()

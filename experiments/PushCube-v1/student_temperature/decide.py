"""Part A's rule (PROTOCOL.md): is a cooler deployment >= 5 pp better on the seed mean?

Usage: .venv/bin/python experiments/PushCube-v1/student_temperature/decide.py \
           RUN/paired.json --out experiments/PushCube-v1/student_temperature/choice.json
"""

import argparse
import json

from torchrl_wamopd.evaluation import PairedResult

MARGIN = 24  # of 480 unit-outcomes (3 seeds x 160 units): 5 pp of the seed mean


def decide(successes: dict[str, int]) -> dict:
    """``successes`` by ``long_iter_s<seed>@<scale>`` -> the rule's answer.

    Examples:
        >>> base = {f"long_iter_s{s}@1": 100 for s in range(3)}
        >>> d = decide({**base, **{f"long_iter_s{s}@0.8": 108 for s in range(3)},
        ...             **{f"long_iter_s{s}@0.6": 100 for s in range(3)}})
        >>> d["s_star"], d["gain"], d["run_part_b"]
        (0.8, 24, True)
    """
    total = {
        sc: sum(successes[f"long_iter_s{s}@{sc}"] for s in range(3)) for sc in ("1", "0.8", "0.6")
    }
    s_star = "0.8" if total["0.8"] >= total["0.6"] else "0.6"
    gain = total[s_star] - total["1"]
    return {"s_star": float(s_star), "gain": gain, "margin": MARGIN, "run_part_b": gain >= MARGIN,
            "totals": total, "successes": successes}  # fmt: skip


def main(argv=None) -> dict:
    p = argparse.ArgumentParser()
    p.add_argument("paired")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    res = PairedResult.from_json(a.paired)
    choice = decide({n: sum(bool(x) for x in res.outcomes(n)) for n in res.policies})
    with open(a.out, "w") as f:
        json.dump(choice, f, indent=2)
    print(json.dumps(choice, indent=2))
    return choice


if __name__ == "__main__":
    main()

"""OPD_PROTOCOL.md amendment 1: on-policy minus off-policy, per unit, mean over seeds.

Both `wamopd eval` folders ran on the same units of one machine (same scenes, banks and
locked noise; the first-observation hashes are checked), so their units pair exactly::

    .venv/bin/python experiments/releases_gen2/offpolicy_table.py runs/gen2/eval_PushCube-v1 \
        runs/gen2/eval_offp_PushCube-v1

``--on-prefix action_only_s --out FILE`` reads the on-policy seeds under another name (the
action-only default's seeds in the controls evaluation) and writes the table to ``FILE``
instead of ``offpolicy_table.json`` in the off-policy folder; ``--off-prefix`` does the
same for the off-policy seeds (amendment 10: ``off_policy_fixed_s``).
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

from torchrl_wamopd.evaluation.result import PairedResult
from torchrl_wamopd.evaluation.statistics import seed_mean_difference


def _by_unit(result: PairedResult, prefix: str) -> tuple[dict, list[str]]:
    names = [n for n in result.policies if re.fullmatch(re.escape(prefix) + r"\d+", n)]
    units = {(u["seed"], u["bank"]): u for u in result.units}
    return units, names


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("on_policy_eval", type=Path)
    p.add_argument("off_policy_eval", type=Path)
    p.add_argument("--on-prefix", default="opd_s", help="the on-policy seeds' name prefix")
    p.add_argument("--off-prefix", default="off_s", help="the off-policy seeds' name prefix")
    p.add_argument("--out", type=Path, default=None, help="the table's file")
    args = p.parse_args(argv)
    on = PairedResult.from_json((args.on_policy_eval / "paired.json").read_text())
    off = PairedResult.from_json((args.off_policy_eval / "paired.json").read_text())
    on_units, on_names = _by_unit(on, args.on_prefix)
    off_units, off_names = _by_unit(off, args.off_prefix)
    if not on_names or not off_names:
        raise ValueError(
            f"no {args.on_prefix}* or {args.off_prefix}* policies in the two evaluations"
        )
    keys = sorted(on_units)
    if keys != sorted(off_units):
        raise ValueError("the two evaluations hold different units")
    for k in keys:
        a = on_units[k]["outcomes"]["released"]["first_obs_sha256"]
        b = off_units[k]["outcomes"]["released"]["first_obs_sha256"]
        if a != b:
            raise ValueError(f"unit {k}: the first observations differ between the evaluations")

    def outcomes(units, name):
        return [bool(units[k]["outcomes"][name]["success"]) for k in keys]

    mean = seed_mean_difference([outcomes(off_units, n) for n in off_names],
                                [outcomes(on_units, n) for n in on_names],
                                clusters=[k[0] for k in keys], num_resamples=10_000,
                                seed=0)  # fmt: skip
    out = {
        "units": len(keys),
        "on_policy": {n: on.success_rate(n) for n in on_names},
        "off_policy": {n: off.success_rate(n) for n in off_names},
        "off_policy_vs_released": {n: off.compare(n) for n in off_names},
        "on_minus_off": mean,
        "on_policy_beats_off_policy": bool(mean["sign_flip_p"] < 0.05 and mean["difference"] > 0),
    }
    out_path = args.out or args.off_policy_eval / "offpolicy_table.json"
    out_path.write_text(json.dumps(out, indent=2))
    print(json.dumps({k: v for k, v in out.items() if k != "off_policy_vs_released"}, indent=1))
    return out


if __name__ == "__main__":
    main()

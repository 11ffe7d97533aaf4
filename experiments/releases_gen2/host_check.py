"""OPD_PROTOCOL.md amendment 10b: does this host reproduce a record made on another host?

Reads two ``wamopd eval`` folders over the same units (scene seed x bank) and, for every
policy the two share, reports whether its fingerprint (the weights evaluated) is the same,
both success rates, and on how many units the outcome is the same; the first observations
of the reference policy must hash alike on every unit, else the scenes differ::

    .venv/bin/python experiments/releases_gen2/host_check.py runs/gen2/eval_ctrl_offp_fixed_DrawSVG-v1 \
        experiments/releases_gen2/DrawSVG-v1/controls/fixed --out host_check.json

It decides nothing: a difference is reported, with the units where it lies.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from torchrl_wamopd.evaluation.result import PairedResult


def compare(new: PairedResult, record: PairedResult) -> dict:
    """The per-policy agreement of ``new`` with ``record`` on their shared units."""
    new_units = {(u["seed"], u["bank"]): u for u in new.units}
    rec_units = {(u["seed"], u["bank"]): u for u in record.units}
    if sorted(new_units) != sorted(rec_units):
        raise ValueError("the two evaluations hold different units")
    keys = sorted(new_units)
    ref = new.reference
    scenes_differ = [
        list(k)
        for k in keys
        if new_units[k]["outcomes"][ref]["first_obs_sha256"]
        != rec_units[k]["outcomes"][ref]["first_obs_sha256"]
    ]
    new_fp = new.config.get("policy_fingerprints", {})
    rec_fp = record.config.get("policy_fingerprints", {})
    policies = {}
    for name in [p for p in new.policies if p in record.policies]:
        a = [bool(new_units[k]["outcomes"][name]["success"]) for k in keys]
        b = [bool(rec_units[k]["outcomes"][name]["success"]) for k in keys]
        policies[name] = {
            "same_weights": new_fp.get(name) is not None and new_fp.get(name) == rec_fp.get(name),
            "success": sum(a) / len(a),
            "record_success": sum(b) / len(b),
            "same_outcome_units": sum(x == y for x, y in zip(a, b)),
            "units_differing": [list(k) for k, x, y in zip(keys, a, b) if x != y],
        }
    return {"units": len(keys), "first_obs_differ": scenes_differ, "policies": policies}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("new_eval", type=Path)
    p.add_argument("record_eval", type=Path)
    p.add_argument("--out", type=Path, default=None, help="write the check here (JSON)")
    args = p.parse_args(argv)
    new = PairedResult.from_json((args.new_eval / "paired.json").read_text())
    record = PairedResult.from_json((args.record_eval / "paired.json").read_text())
    out = compare(new, record)
    if args.out is not None:
        args.out.write_text(json.dumps(out, indent=2))
    brief = {n: {k: v for k, v in r.items() if k != "units_differing"} for n, r in out["policies"].items()}
    print(json.dumps({"units": out["units"], "first_obs_differ": len(out["first_obs_differ"]),
                      "policies": brief}, indent=1))  # fmt: skip
    return out


if __name__ == "__main__":
    main()

"""OPD_PROTOCOL.md amendment 10d: one result from this host's evaluation and a record's rows.

The evaluations must hold the same units; every unit's first observation is checked between
them (`controls_table.merge`). The first evaluation's rows win; later ones add only the rows
it lacks. ``--copy NEW=OLD`` adds row NEW as a copy of row OLD (the same policy under a second
name, e.g. where two selection rules pick the same epoch)::

    .venv/bin/python experiments/releases_gen2/merge_evals.py runs/gen2/merged_DrawSVG-v1 \
        runs/gen2/eval_ctrl_offp_fixed_DrawSVG-v1 experiments/releases_gen2/DrawSVG-v1/controls/fixed \
        --copy screening_sel_s1=fixed_package_s1

It writes ``OUT/paired.json`` and ``OUT/paired.md``; the config's ``merged_from`` names the
inputs and ``copies`` the copied rows.
"""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

from torchrl_wamopd.evaluation.result import PairedResult


def _merge():
    spec = importlib.util.spec_from_file_location(
        "gen2_controls_table", Path(__file__).with_name("controls_table.py")
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.merge


def main(argv=None) -> PairedResult:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out", type=Path)
    p.add_argument("evals", type=Path, nargs="+", help="`wamopd eval` folders, the first wins")
    p.add_argument("--copy", nargs="*", default=[], metavar="NEW=OLD")
    args = p.parse_args(argv)
    results = [PairedResult.from_json((e / "paired.json").read_text()) for e in args.evals]
    merged = _merge()(results)
    copies = dict(c.split("=", 1) for c in args.copy)
    policies = list(merged.policies)
    for new, old in copies.items():
        if old not in policies:
            raise ValueError(f"--copy {new}={old}: no row {old!r} in {policies}")
        if new in policies:
            raise ValueError(f"--copy {new}={old}: row {new!r} exists already")
        policies.append(new)
    units = [{**u, "outcomes": {**u["outcomes"], **{n: u["outcomes"][o] for n, o in copies.items()}}}
             for u in merged.units]  # fmt: skip
    prints = dict(merged.config["policy_fingerprints"])
    prints.update({n: prints[o] for n, o in copies.items() if o in prints})
    config = {**merged.config, "policies": policies, "policy_fingerprints": prints,
              "merged_from": [str(e) for e in args.evals], "copies": copies}  # fmt: skip
    result = PairedResult(config, units)
    args.out.mkdir(parents=True, exist_ok=True)
    result.to_json(args.out / "paired.json")
    (args.out / "paired.md").write_text(result.to_markdown())
    print(f"{len(units)} units, rows {policies} -> {args.out}")
    return result


if __name__ == "__main__":
    main()

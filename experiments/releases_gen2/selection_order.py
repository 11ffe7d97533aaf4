"""OPD_PROTOCOL.md amendment 11: the epoch the paper's selection order picks in a finished run.

A default OPD run (``selection="disagreement"``) screens every trained epoch and keeps each
epoch's adapters; ``selected/selection.json`` holds the screening history. This script applies
``selection="screening"`` (success, then progress, then lower calibration loss; trained epochs
only, as the default's ``selection_includes_start=False``) to that same history, so the two rules
are compared on the same checkpoints without training anything again::

    .venv/bin/python experiments/releases_gen2/selection_order.py \
        runs/gen2/ctrl_DrawSVG-v1/fixed_package/seed{0,1,2} --name screening_sel --out picks.json

It prints one ``NAME_s<seed>=ADAPTERS`` per run, the form ``wamopd eval --adapters`` reads.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from torchrl_wamopd.trainers.opd_screening import CheckpointSelector


def pick(run: Path) -> dict:
    """Both rules' epochs of one run folder, and the screening order's adapters file."""
    sel = json.loads((run / "selected" / "selection.json").read_text())
    trained = [e for e in sel["history"] if e["iteration"] >= 1]
    if not trained:
        raise ValueError(f"{run}: selection.json has no trained epoch")
    best = max(trained, key=CheckpointSelector.selection_key)
    adapters = run / "checkpoints" / f"iter_{best['iteration']:03d}" / "adapters.safetensors"
    if not adapters.is_file():
        raise FileNotFoundError(f"{run}: no adapters for epoch {best['iteration']} ({adapters})")
    return {
        "disagreement_epoch": sel["selected"]["iteration"],
        "screening_epoch": best["iteration"],
        "screening_successes": best["screening_successes"],
        "adapters": str(adapters),
    }


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", type=Path, nargs="+", help="run folders .../seed<s>")
    p.add_argument("--name", default="screening_sel", help="the evaluated policies' name prefix")
    p.add_argument("--out", type=Path, default=None, help="write the picks here (JSON)")
    args = p.parse_args(argv)
    picks = {}
    for run in args.runs:
        seed = run.name.removeprefix("seed")
        if not seed.isdigit():
            raise ValueError(f"{run}: a run folder is named seed<s>")
        picks[f"{args.name}_s{seed}"] = pick(run)
    if args.out is not None:
        args.out.write_text(json.dumps(picks, indent=2))
    for name, entry in picks.items():
        print(f"{name}={entry['adapters']}")
    return picks


if __name__ == "__main__":
    main()

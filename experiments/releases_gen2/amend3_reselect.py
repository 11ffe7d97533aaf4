"""Amendment 3 of OPD_PROTOCOL.md: re-apply the selection rule without the released student.

For every stored OPD run (``<run>/selected/selection.json`` with its ranking), apply
:func:`~torchrl_wamopd.evaluation.selection.select_checkpoint` to the trained rounds only
(``iter_000``, the released student, left out) and report whether the choice changes. With
``--export DIR``, the newly selected round's adapters (``<run>/checkpoints/iter_NNN/``) are
copied to ``DIR/<run name>/adapters.safetensors`` next to the new ``selection.json``.

    python experiments/releases_gen2/amend3_reselect.py runs/gen2/opd_PushCube-v1/seed*
    python experiments/releases_gen2/amend3_reselect.py runs/gen2/opd_DrawSVG-v1/seed0 \
        --export runs/gen2/opd_DrawSVG-v1/amend3
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from torchrl_wamopd.evaluation.selection import SelectionRule, select_checkpoint
from torchrl_wamopd.utils.io import atomic_write_json, read_json

FIELDS = ("name", "action_disagreement", "plan_disagreement", "screening_successes",
          "screening_scenes", "screening_banks")  # fmt: skip


def reselect(run: Path) -> dict:
    """The stored choice and the choice among trained rounds only, for one run folder."""
    stored = read_json(run / "selected" / "selection.json", what="OPD selection record")
    rule = SelectionRule(**{k: v for k, v in stored["rule"].items() if k != "description"})
    trained = [{k: r.get(k) for k in FIELDS} for r in stored["ranking"] if r["name"] != "iter_000"]
    # the rule's last tie-break prefers the earlier round: candidates in iteration order
    trained.sort(key=lambda r: int(r["name"].split("_")[1]))
    pick = select_checkpoint(trained, rule=rule)
    return {"run": str(run), "stored": f"iter_{int(stored['selected']['iteration']):03d}",
            "amended": pick["selected"], "reason": pick["reason"], "selection": pick}  # fmt: skip


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("runs", nargs="+", type=Path)
    p.add_argument("--export", type=Path, default=None)
    a = p.parse_args(argv)
    for run in a.runs:
        r = reselect(run)
        same = "unchanged" if r["stored"] == r["amended"] else "CHANGED"
        print(f"{run}: stored {r['stored']} -> amended {r['amended']} ({same}); {r['reason']}")
        if a.export is not None:
            out = a.export / run.name
            out.mkdir(parents=True, exist_ok=True)
            src = run / "checkpoints" / r["amended"] / "adapters.safetensors"
            shutil.copyfile(src, out / "adapters.safetensors.tmp")
            (out / "adapters.safetensors.tmp").replace(out / "adapters.safetensors")
            atomic_write_json(out / "selection.json", r["selection"])


if __name__ == "__main__":
    main()

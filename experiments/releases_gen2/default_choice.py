"""OPD_PROTOCOL.md amendment 7: amendment 2's choice of the default over every pair it names.

The rule (amendment 2, unchanged): the candidate whose three seeds' selected checkpoints
have the most screening successes in total wins; ties go to the current default. Amendment 2
counted PushCube-v1; amendment 7 adds DrawSVG-v1. Each candidate's selection records (the
``selection.json`` of every seed's selected checkpoint, committed under ``experiments/``) are
listed in :data:`SOURCES`; only screening units are read, never held-out ones::

    .venv/bin/python experiments/releases_gen2/default_choice.py            # print the choice
    .venv/bin/python experiments/releases_gen2/default_choice.py --write    # and store it

With ``--write`` the result goes to ``default_choice.json`` beside this script.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from torchrl_wamopd.utils.io import atomic_write_json, read_json

HERE = Path(__file__).resolve().parent
#: the candidates, the current default first (it wins ties); amendment 2 moved it to action-only
CANDIDATES = ("action_only", "joint", "fixed_package")
PUSH, DRAW = "PushCube-v1/", "DrawSVG-v1/"
#: candidate -> task -> the selection record of each training seed 0, 1, 2 (relative to HERE)
SOURCES = {
    "action_only": {
        "PushCube-v1": [f"{PUSH}controls/selection_action_only_seed{s}.json" for s in range(3)],
        "DrawSVG-v1": [f"{DRAW}opd_amend3/selection_seed{s}.json" for s in range(3)],
    },
    "joint": {  # PushCube-v1: the joint default of amendment 2's table
        "PushCube-v1": [f"{PUSH}opd/selection_seed{s}.json" for s in range(3)],
        "DrawSVG-v1": [f"{DRAW}controls/selection_joint_seed{s}.json" for s in range(3)],
    },
    "fixed_package": {
        # amendment 7b: the default (action-only) with the fixed-package override, as on DrawSVG-v1
        "PushCube-v1": [f"{PUSH}controls/selection_fixed_package_ao_seed{s}.json" for s in range(3)],
        "DrawSVG-v1": [f"{DRAW}controls/selection_fixed_package_seed{s}.json" for s in range(3)],
    },
}


def choose(totals: dict[str, int | None]) -> str | None:
    """The candidate with the most screening successes; ``None`` if any total is missing.

    Ties go to the earlier candidate in :data:`CANDIDATES` (the current default first).

    Examples:
        >>> choose({"action_only": 69, "joint": 69, "fixed_package": 60})
        'action_only'
        >>> choose({"action_only": 69, "joint": 70, "fixed_package": 60})
        'joint'
        >>> choose({"action_only": 69, "joint": None, "fixed_package": 60}) is None
        True
    """
    if any(totals.get(c) is None for c in CANDIDATES):
        return None  # amendment 7: no choice unless every candidate's runs finished
    best = CANDIDATES[0]
    for name in CANDIDATES[1:]:
        if totals[name] > totals[best]:
            best = name
    return best


def screening(paths: list[str], root: Path = HERE) -> list[dict] | None:
    """Each record's selected checkpoint: its round and screening successes (``None``: missing)."""
    out = []
    for rel in paths:
        path = root / rel
        if not path.is_file():
            return None
        rec = read_json(path, what="OPD selection record")
        sel = rec["selected"]
        if isinstance(sel, str):  # amendment 3's re-selection names the round; read its ranking row
            sel = next(r for r in rec["ranking"] if r["name"] == sel)
            sel = {**sel, "iteration": int(sel["name"].split("_")[1])}
        units = int(sel["screening_scenes"]) * int(sel["screening_banks"])
        out.append({"record": rel, "iteration": int(sel["iteration"]), "units": units,
                    "screening_successes": int(sel["screening_successes"])})  # fmt: skip
    return out


def default_choice(root: Path = HERE) -> dict:
    """Per candidate and task the seeds' screening successes, the totals and the choice."""
    per, totals = {}, {}
    for cand, tasks in SOURCES.items():
        per[cand] = {task: screening(paths, root) for task, paths in tasks.items()}
        done = all(v is not None for v in per[cand].values())
        totals[cand] = (
            sum(r["screening_successes"] for v in per[cand].values() for r in v) if done else None
        )
    units = {c: sum(r["units"] for v in per[c].values() if v for r in v) for c in CANDIDATES}
    return {"rule": "most screening successes over the tasks' selected checkpoints; ties to "
                    f"{CANDIDATES[0]} (the current default)",
            "per_candidate": per, "totals": totals, "units_per_candidate": units,
            "chosen": choose(totals)}  # fmt: skip


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--write", action="store_true", help="store default_choice.json here")
    args = p.parse_args(argv)
    out = default_choice()
    for cand in CANDIDATES:
        seeds = {t: [r["screening_successes"] for r in v] if v else "missing"
                 for t, v in out["per_candidate"][cand].items()}  # fmt: skip
        print(
            f"{cand:14s} {seeds} total {out['totals'][cand]} of {out['units_per_candidate'][cand]}"
        )
    print("chosen:", out["chosen"] or "none (a candidate's runs are missing)")
    if args.write:
        atomic_write_json(HERE / "default_choice.json", out)
    return out


if __name__ == "__main__":
    main()

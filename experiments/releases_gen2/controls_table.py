"""OPD_PROTOCOL.md amendment 2: issue 41's control rows and the default's choice.

Reads ``wamopd eval`` folders of the same units (students named ``<row>_s<seed>``, default
OPD as ``opd_s<seed>``; teacher and released from the shared cache), merged unit by unit
after checking that every unit's first observation is the same in each, and the OPD run
folders' ``selected/selection.json`` for the choice rule::

    .venv/bin/python experiments/releases_gen2/controls_table.py runs/gen2/eval_ctrl_PushCube-v1 \
        runs/gen2/eval_PushCube-v1 runs/gen2/eval_ctrl_ppo_PushCube-v1 \
        --default-runs runs/gen2/opd_PushCube-v1 --control-runs runs/gen2/ctrl_PushCube-v1

Writes ``controls_table.json`` into the first folder and prints the table. Amendment 7's
DrawSVG-v1 rows, whose default OPD seeds (action-only) were evaluated as ``opd_s<seed>``, read
them as the action-only row with ``--rename opd=action_only`` (the default's choice is then
``default_choice.py``'s, so ``--default-runs`` and ``--control-runs`` are left out)::

    .venv/bin/python experiments/releases_gen2/controls_table.py runs/gen2/eval_ctrl_joint_DrawSVG-v1 \
        runs/gen2/eval_DrawSVG-v1_amend3 runs/gen2/eval_ctrl_fixed_DrawSVG-v1 --rename opd=action_only
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from torchrl_wamopd.evaluation.result import PairedResult
from torchrl_wamopd.evaluation.statistics import seed_mean_difference

ROWS = (
    "opd",
    "action_only",
    "joint",
    "fixed_package",
    "fixed_package_ao",
    "off_policy_demos",
    "ppo",
    "dtf",
)
#: the candidates of the default's choice, the current default first (it wins ties)
CANDIDATES = ("opd", "action_only", "fixed_package")


def seed_names(result: PairedResult, row: str) -> list[str]:
    """The evaluated policies of one row, ``<row>_s0``, ``<row>_s1``, ... in seed order."""
    names = [
        n
        for n in result.policies
        if n.rsplit("_s", 1)[0] == row and n.rsplit("_s", 1)[-1].isdigit()
    ]
    return sorted(names, key=lambda n: int(n.rsplit("_s", 1)[1]))


def screening_successes(run_root: Path, seeds=(0, 1, 2)) -> list[int]:
    """``screening_successes`` of each seed's selected checkpoint (screening units only)."""
    out = []
    for s in seeds:
        sel = json.loads((run_root / f"seed{s}" / "selected" / "selection.json").read_text())
        out.append(int(sel["selected"]["screening_successes"]))
    return out


def choose_default(totals: dict[str, int | None]) -> str:
    """The candidate with the most screening successes; ties (and missing rows) keep the first.

    Examples:
        >>> choose_default({"opd": 50, "action_only": 50, "fixed_package": 49})
        'opd'
        >>> choose_default({"opd": 50, "action_only": 52, "fixed_package": None})
        'action_only'
    """
    best = CANDIDATES[0]
    for name in CANDIDATES[1:]:
        if totals.get(name) is not None and totals[name] > totals[best]:
            best = name
    return best


def merge(results: list[PairedResult]) -> PairedResult:
    """One result holding every policy of ``results``, which must hold the same units.

    The first result's rows (and their fingerprints) win; later results add only the rows
    it lacks.

    Raises:
        ValueError: the results hold different units, or a unit's first observation
            (of the reference policy) differs between them.
    """
    first = results[0]
    keys = [(u["seed"], u["bank"]) for u in first.units]
    policies = list(first.policies)
    units = {(u["seed"], u["bank"]): {**u, "outcomes": dict(u["outcomes"])} for u in first.units}
    for r in results[1:]:
        if sorted((u["seed"], u["bank"]) for u in r.units) != sorted(keys):
            raise ValueError("the evaluations hold different units")
        for u in r.units:
            k = (u["seed"], u["bank"])
            a = units[k]["outcomes"][first.reference]["first_obs_sha256"]
            b = u["outcomes"][r.reference]["first_obs_sha256"]
            if a != b:
                raise ValueError(f"unit {k}: the first observations differ between the evaluations")
            units[k]["outcomes"].update(
                {n: o for n, o in u["outcomes"].items() if n not in policies}
            )
        policies += [n for n in r.policies if n not in policies]
    prints: dict = {}  # each row's fingerprint from the result its outcomes came from
    for r in results:
        for n, fp in (r.config.get("policy_fingerprints") or {}).items():
            prints.setdefault(n, fp)
    config = {**first.config, "policies": policies, "policy_fingerprints": prints}
    return PairedResult(config, [units[k] for k in keys])


def rename(result: PairedResult, rows: dict[str, str]) -> PairedResult:
    """``result`` with each row ``old``'s seeds ``old_s<k>`` named ``new_s<k>``.

    Raises:
        ValueError: a row to rename has no seeds, or its new name is taken.
    """
    if not rows:
        return result
    names = {}
    for old, new in rows.items():
        seeds = seed_names(result, old)
        if not seeds:
            raise ValueError(f"--rename {old}={new}: no {old}_s<seed> policies in the evaluations")
        if seed_names(result, new):
            raise ValueError(f"--rename {old}={new}: {new}_s<seed> policies exist already")
        names.update({n: f"{new}_s{n.rsplit('_s', 1)[1]}" for n in seeds})
    units = [{**u, "outcomes": {names.get(k, k): v for k, v in u["outcomes"].items()}}
             for u in result.units]  # fmt: skip
    policies = [names.get(n, n) for n in result.policies]
    return PairedResult({**result.config, "policies": policies}, units)


def table(result: PairedResult) -> dict:
    """Per row: seeds' success, each seed vs released, seed mean vs released and vs OPD."""
    units = result.units
    keys = [(u["seed"], u["bank"]) for u in units]
    clusters = [k[0] for k in keys]

    def outcomes(name):
        return [bool(u["outcomes"][name]["success"]) for u in units]

    released = outcomes(result.reference)
    opd = [outcomes(n) for n in seed_names(result, "opd")]
    chosen = [outcomes(n) for n in seed_names(result, "action_only")]  # the default chosen
    rows = {}
    for row in ROWS:
        names = seed_names(result, row)
        if not names:
            continue
        mine = [outcomes(n) for n in names]
        entry = {
            "seeds": {n: result.success_rate(n) for n in names},
            "vs_released_per_seed": {
                n: {k: c[k] for k in ("difference", "mcnemar_p", "ci_low", "ci_high")}
                for n, c in ((n, result.compare(n)) for n in names)  # one bootstrap per seed
            },
        }
        if len(names) >= 2:  # a mean over fewer than two seeds is not reported as a mean
            entry["mean_vs_released"] = seed_mean_difference(released, mine, clusters=clusters,
                                                             num_resamples=10_000, seed=0)  # fmt: skip
            if row != "opd" and len(opd) >= 2:
                entry["mean_vs_default_opd"] = seed_mean_difference(opd, mine, clusters=clusters,
                                                                    num_resamples=10_000, seed=0)  # fmt: skip
            if row != "action_only" and len(chosen) >= 2:  # against the default as chosen
                entry["mean_vs_action_only"] = seed_mean_difference(chosen, mine, clusters=clusters,
                                                                    num_resamples=10_000, seed=0)  # fmt: skip
        rows[row] = entry
    return {
        "units": len(units),
        "teacher": result.success_rate("teacher"),
        "released": result.success_rate(result.reference),
        "rows": rows,
    }


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("eval_dirs", type=Path, nargs="+")
    p.add_argument("--default-runs", type=Path, default=None)
    p.add_argument("--control-runs", type=Path, default=None)
    p.add_argument("--rename", action="append", default=[], metavar="OLD=NEW",
                   help="read the row OLD's seeds as the row NEW's")  # fmt: skip
    args = p.parse_args(argv)
    results = [PairedResult.from_json((d / "paired.json").read_text()) for d in args.eval_dirs]
    result = rename(merge(results), dict(r.split("=", 1) for r in args.rename))
    out = table(result)
    if args.default_runs is None or args.control_runs is None:
        _write(args.eval_dirs[0], out)
        return out
    roots = {"opd": args.default_runs, "action_only": args.control_runs / "action_only",
             "fixed_package": args.control_runs / "fixed_package"}  # fmt: skip
    per_seed = {}
    for name, root in roots.items():
        try:
            per_seed[name] = screening_successes(root)
        except FileNotFoundError:
            per_seed[name] = None
    totals = {k: (sum(v) if v is not None else None) for k, v in per_seed.items()}
    out["default_choice"] = {
        "screening_successes": per_seed,
        "totals": totals,
        "units_per_candidate": 60,
        "chosen": choose_default(totals),
    }
    _write(args.eval_dirs[0], out)
    return out


def _write(folder: Path, out: dict) -> None:
    (folder / "controls_table.json").write_text(json.dumps(out, indent=2))
    print(json.dumps({k: v for k, v in out.items() if k != "rows"}, indent=1))
    for row, e in out["rows"].items():
        m = e.get("mean_vs_released", {})
        d = e.get("mean_vs_default_opd", {})
        print(f"{row:18s} seeds {[round(v * 100, 1) for v in e['seeds'].values()]} "
              f"vs released {m.get('difference', float('nan')) * 100:+.1f} pp p={m.get('sign_flip_p')} "
              f"vs OPD {d.get('difference', float('nan')) * 100:+.1f} pp p={d.get('sign_flip_p')}")  # fmt: skip
        if "mean_vs_action_only" in e:
            a = e["mean_vs_action_only"]
            print(f"{'':18s} vs action-only OPD (the default) {a['difference'] * 100:+.1f} pp "
                  f"p={a['sign_flip_p']} [{a['ci_low'] * 100:+.1f}, {a['ci_high'] * 100:+.1f}]")  # fmt: skip


if __name__ == "__main__":
    main()

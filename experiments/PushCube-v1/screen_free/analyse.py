"""Part B's and Part D's rules and tables (PROTOCOL.md) from a held-out run.

Usage: .venv/bin/python experiments/PushCube-v1/screen_free/analyse.py \
           runs/screen_free/heldout/paired.json --runs runs/screen_free \
           --host docs/results/pushcube_temperature/heldout/paired.json \
           [--earlier docs/results/pushcube_student_temperature/heldout/paired.json]
       .venv/bin/python experiments/PushCube-v1/screen_free/analyse.py --part d \
           runs/screen_free/pull_heldout/paired.json --runs runs/screen_free \
           --host docs/results/pullcube_long_iter_replication/paired.json

Part B: training seeds 3-5 (``long_iter_s<k>``), the students at 1 named ``...@1``. Part D
(``wamopd eval --noise-scales``): PullCube-v1's seeds 0-2, run folders
``pullcube_long_iter_s<k>``, the students at 1 under their plain names.

``--host``: an earlier held-out file of this host whose teacher and released outcomes
must be identical (the cache check). ``--earlier``: round 23's students of seeds 0-2 at
0.6, for the descriptive six-seed mean (only when s_dep is 0.6). Writes part_b.{md,json}
next to this file (part_d.* for Part D), or in ``--out-dir``.
"""

import argparse
import json
from pathlib import Path

from torchrl_wamopd.evaluation import (
    PairedResult,
    discordant_counts,
    mcnemar_exact,
    paired_bootstrap_ci,
    seed_mean_difference,
)

HERE = Path(__file__).parent
SEEDS = (3, 4, 5)
PPO_LOWER_BOUND = 160_000  # round 21: no PPO-from-scratch seed mean reaches the teacher up to here


def pair_stats(ref: list, new: list, clusters: list) -> dict:
    better, worse = discordant_counts(ref, new)
    lo, hi = paired_bootstrap_ci(ref, new, clusters=clusters, seed=0)
    return {"difference": (sum(new) - sum(ref)) / len(new), "discordant_better": better,
            "discordant_worse": worse, "mcnemar_p": mcnemar_exact(ref, new),
            "ci_low": lo, "ci_high": hi}  # fmt: skip


def mean_line(name: str, m: dict) -> str:
    return (f"mean of {m.get('k', 3)} seeds vs {name}: {100 * m['mean_other']:.1f} %, "
            f"{100 * m['difference']:+.1f} pp, sign-flip p={m['sign_flip_p']:.3g}, "
            f"95 % CI [{100 * m['ci_low']:+.1f}, {100 * m['ci_high']:+.1f}] pp")  # fmt: skip


def load_checked(heldout: str, host: str) -> PairedResult:
    """The held-out run, after checking its units and references against ``host``'s."""
    res, ref_run = PairedResult.from_json(heldout), PairedResult.from_json(host)
    if [(u["seed"], u["bank"]) for u in res.units] != [
        (u["seed"], u["bank"]) for u in ref_run.units
    ]:
        raise SystemExit("the two files hold different units")
    for ref in ("teacher", "released"):
        if res.outcomes(ref) != ref_run.outcomes(ref):
            raise SystemExit(f"{ref}'s outcomes differ from --host's")
    return res


def add_six_seeds(out: dict, lines: list, refs: dict, six: list, clusters: list) -> None:
    """The descriptive six-seed means against the released student and the teacher."""
    for ref in ("released", "teacher"):
        m = seed_mean_difference(refs[ref], six, clusters=clusters, seed=0)
        out[f"six_seeds_vs_{ref}"] = m
        lines.append("descriptive, " + mean_line(ref, {**m, "k": 6}))


def write_part(part: str, out: dict, lines: list, out_dir=HERE) -> None:
    """Print the lines and write part_<part>.{md,json} in ``out_dir`` (default: next to this file)."""
    text = "\n".join(lines)
    print(text)
    (Path(out_dir) / f"part_{part}.md").write_text(text + "\n")
    (Path(out_dir) / f"part_{part}.json").write_text(json.dumps(out, indent=1) + "\n")


def main(argv=None) -> dict:
    p = argparse.ArgumentParser()
    p.add_argument("heldout")
    p.add_argument("--runs", required=True, help="folder with long_iter_s<seed>/selected/")
    p.add_argument("--host", required=True)
    p.add_argument("--earlier", default=None)
    p.add_argument("--part", choices=("b", "d", "f"), default="b")
    p.add_argument("--twins", default=None, help="Part F: Part B's held-out paired.json")
    p.add_argument("--out-dir", default=str(HERE), help="where part_<part>.* go")
    a = p.parse_args(argv)
    seeds, run_prefix, at1 = (SEEDS, "", "@1") if a.part == "b" else ((0, 1, 2), "pullcube_", "")
    name = "long_iter_act" if a.part == "f" else "long_iter"
    other = "Part B's twin" if a.part == "f" else "scale 1"
    if a.part == "f":
        seeds, run_prefix = SEEDS, ""
    res = load_checked(a.heldout, a.host)
    units = res.units
    s = json.loads((HERE / "choice.json").read_text())["s_dep"]
    clusters, n = [u["seed"] for u in units], len(units)
    cool = [res.outcomes(f"{name}_s{k}@{s:g}") for k in seeds]
    if a.part == "f":  # the "scale 1" column holds Part B's twin at s_dep
        twins = PairedResult.from_json(a.twins)
        warm = [twins.outcomes(f"long_iter_s{k}@{s:g}") for k in seeds]
    else:
        warm = [res.outcomes(f"long_iter_s{k}{at1}") for k in seeds]
    refs = {"released": res.outcomes("released"), "teacher": res.outcomes("teacher")}
    if a.part != "f":
        refs[f"released@{s:g}"] = res.outcomes(f"released@{s:g}")
    out = {"s_dep": s, "units": n, "seeds": {}, "references": {k: sum(v) for k, v in refs.items()}}
    lines = ["references: " + ", ".join(f"{k} {v}/{n}" for k, v in out["references"].items())]
    for k, c, w in zip(seeds, cool, warm):
        run = Path(a.runs) / f"{run_prefix}{name}_s{k}"
        sel = json.loads((run / "selected" / "selection.json").read_text())
        entry = sel["selected"]
        row = {"successes": sum(c), "scale1_successes": sum(w), "iteration": entry["iteration"],
               "env_steps": entry["env_steps"], "screen_env_steps": entry["screen_env_steps"],
               "released": pair_stats(refs["released"], c, clusters),
               "scale1": pair_stats(w, c, clusters)}  # fmt: skip
        out["seeds"][k] = row
        lines.append(
            f"seed {k} (iteration {row['iteration']}, {row['env_steps']} env steps, "
            f"{row['screen_env_steps']} screening): {sum(c)}/{n} at {s:g} ({sum(w)} {'at 1' if a.part != 'f' else other}); "
            f"vs released {100 * row['released']['difference']:+.1f} pp "
            f"({row['released']['discordant_better']}/{row['released']['discordant_worse']}), "
            f"exact McNemar p={row['released']['mcnemar_p']:.3g}; vs {other} "
            f"{100 * row['scale1']['difference']:+.1f} pp, p={row['scale1']['mcnemar_p']:.3g}"
        )
    for ref, r in [*refs.items(), ("the same students at 1" if a.part != "f" else other, warm)]:
        m = seed_mean_difference(r, cool, clusters=clusters, seed=0)
        out[f"mean_vs_{ref}"] = m
        lines.append(mean_line(ref, m))
    m = seed_mean_difference(refs["released"], warm, clusters=clusters, seed=0)
    out["scale1_mean_vs_released"] = m
    lines.append(f"{'at scale 1' if a.part != 'f' else other}: " + mean_line("released", m))
    total, need = sum(map(sum, cool)), 3 * sum(refs["teacher"])
    steps = sum(r["env_steps"] + r["screen_env_steps"] for r in out["seeds"].values()) / 3
    out.update(total=total, needed=need, reaches_teacher=total >= need, mean_env_steps=steps)
    lines.append(f"rule: {total} of {3 * n} at {s:g} (seed mean {100 * total / (3 * n):.1f} %) "
                 f"against {need} needed (teacher {100 * need / (3 * n):.1f} %) -> "
                 f"{'reaches' if total >= need else 'does not reach'} the teacher")  # fmt: skip
    if total >= need:
        out["ratio_upper_bound"] = steps / PPO_LOWER_BOUND
        lines.append(f"env steps {steps:.0f} (mean, all counted) against PPO's > "
                     f"{PPO_LOWER_BOUND}: ratio < {steps / PPO_LOWER_BOUND:.4f} (1/20 = 0.05)")  # fmt: skip
    if a.earlier and s == 0.6:
        old = PairedResult.from_json(a.earlier)
        six = [old.outcomes(f"long_iter_s{k}@0.6") for k in (0, 1, 2)] + cool
        add_six_seeds(out, lines, refs, six, clusters)
    if a.part == "d":
        m = out["mean_vs_the same students at 1"]
        out["transfers"] = m["difference"] > 0 and m["sign_flip_p"] < 0.05
        lines.append(f"rule (Part D): {100 * m['difference']:+.1f} pp over scale 1, sign-flip p="
                     f"{m['sign_flip_p']:.3g} -> {'transfers' if out['transfers'] else 'does not transfer'}")  # fmt: skip
    write_part(a.part, out, lines, a.out_dir)
    return out


if __name__ == "__main__":
    main()

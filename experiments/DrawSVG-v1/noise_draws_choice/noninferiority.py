"""Amendment 1's rule: is the challenger non-inferior in success on fresh screening units?

Usage: .venv/bin/python experiments/DrawSVG-v1/noise_draws_choice/noninferiority.py \
           --paired runs/opd_drawsvg_noise_draws/screen80/paired.json \
           --incumbent shared_iter --challenger shared_iter_k16 --margin 0.05 \
           --choice experiments/DrawSVG-v1/noise_draws_choice/choice.json --out-dir DIR

Successes are summed over training seeds 0, 1, 2 of each recipe on every unit of the
report. The challenger is adopted iff its mean screening action disagreement (from
``choice.json``, the in-run screening of scenes 900000-900009) is below the incumbent's
and its total successes are at least the incumbent's minus ``margin`` x units x seeds.
Writes ``noninferiority.{md,json}`` into ``--out-dir``.
"""

import argparse
import json
import math
from pathlib import Path

SEEDS = (0, 1, 2)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser()
    p.add_argument("--paired", required=True)
    p.add_argument("--incumbent", required=True)
    p.add_argument("--challenger", required=True)
    p.add_argument("--margin", type=float, default=0.05)
    p.add_argument("--choice", required=True, help="choice.json with the screening disagreement")
    p.add_argument("--out-dir", required=True)
    a = p.parse_args(argv)
    units = json.loads(Path(a.paired).read_text())["units"]
    names = [f"{r}_s{s}" for r in (a.incumbent, a.challenger) for s in SEEDS] + ["released"]
    missing = [n for n in names if any(n not in u["outcomes"] for u in units)]
    if missing:
        raise SystemExit(f"{a.paired}: no outcomes for {sorted(set(missing))}")
    wins = {n: sum(bool(u["outcomes"][n]["success"]) for u in units) for n in names}
    total = {r: sum(wins[f"{r}_s{s}"] for s in SEEDS) for r in (a.incumbent, a.challenger)}
    choice = json.loads(Path(a.choice).read_text())
    dis = {}
    for r in (a.incumbent, a.challenger):
        row = next((c for c in choice["rows"] if c["candidate"] == r), None)
        if row is None:
            raise SystemExit(f"{a.choice}: no candidate {r!r}")
        dis[r] = row["mean_action_disagreement"]
    n = len(units) * len(SEEDS)
    allowed = math.ceil(a.margin * n - 1e-9)
    lower_dis = dis[a.challenger] < dis[a.incumbent]
    non_inferior = total[a.challenger] >= total[a.incumbent] - allowed
    adopted = lower_dis and non_inferior
    seeds = {u["seed"] for u in units}
    lines = [
        f"{len(units)} units (scenes {min(seeds)}-{max(seeds)} x banks "
        f"{sorted({u['bank'] for u in units})}), training seeds {list(SEEDS)}; "
        f"released {wins['released']}/{len(units)}.",
        "",
        "| recipe | successes per seed | total | mean | screening disagreement |",
        "|---|---|---|---|---|",
    ]
    for r in (a.incumbent, a.challenger):
        per = ", ".join(f"{wins[f'{r}_s{s}']}/{len(units)}" for s in SEEDS)
        lines.append(
            f"| {r} | {per} | {total[r]}/{n} | {100 * total[r] / n:.1f} % | {dis[r]:.4f} |"
        )
    lines += [
        "",
        f"Rule: adopt {a.challenger} iff its screening disagreement is below {a.incumbent}'s "
        f"({'yes' if lower_dis else 'no'}) and its total is at least {a.incumbent}'s minus "
        f"{allowed} ({a.margin:.0%} of {n}): {total[a.challenger]} >= "
        f"{total[a.incumbent] - allowed} ({'yes' if non_inferior else 'no'}). "
        f"Default: **{a.challenger if adopted else a.incumbent}**.",
    ]
    out = Path(a.out_dir)
    (out / "noninferiority.md").write_text("\n".join(lines) + "\n")
    result = {"units": len(units), "successes": wins, "totals": total, "disagreement": dis,
              "allowed_deficit": allowed, "adopted": adopted,
              "default": a.challenger if adopted else a.incumbent}  # fmt: skip
    (out / "noninferiority.json").write_text(json.dumps(result, indent=1) + "\n")
    print("\n".join(lines))
    return result


if __name__ == "__main__":
    main()

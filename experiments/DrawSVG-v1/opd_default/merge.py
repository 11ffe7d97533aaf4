"""Join held-out runs over disjoint scenes into one ``paired.json`` (amendment 4's extension).

Usage:
    .venv/bin/python experiments/DrawSVG-v1/opd_default/merge.py A/paired.json B/paired.json \
        --policies teacher released scaled_iter_shared_s0 ... --out MERGED/paired.json

Keeps the named policies of every run (each run must have them all, with the same
policy fingerprints, the same banks and horizon), refuses a unit that appears twice,
and writes the units in scene order with the first run's config (seeds = the union).
"""

import argparse
from pathlib import Path

from torchrl_wamopd.evaluation import PairedResult


def main(argv=None) -> PairedResult:
    p = argparse.ArgumentParser()
    p.add_argument("paired", nargs="+")
    p.add_argument("--policies", nargs="+", required=True)
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    runs = [PairedResult.from_json(f) for f in a.paired]
    base = runs[0].config
    units, seen, seeds = [], set(), []
    for f, r in zip(a.paired, runs):
        cfg = r.config
        for k in ("banks", "max_macro_steps", "reference", "tasks"):
            if cfg.get(k) != base.get(k):
                raise ValueError(f"{f}: {k} = {cfg.get(k)!r}, the first run has {base.get(k)!r}")
        for q in a.policies:
            if q not in cfg["policies"]:
                raise ValueError(f"{f} has no policy {q!r} (it has {cfg['policies']})")
            if cfg["policy_fingerprints"][q] != base["policy_fingerprints"][q]:
                raise ValueError(f"{f}: policy {q!r} is another model than in {a.paired[0]}")
        seeds += [s for s in cfg["seeds"] if s not in seeds]
        for u in r.units:
            key = (u["task"], u["seed"], str(u["bank"]))
            if key in seen:
                raise ValueError(f"{f}: unit {key} is in an earlier run too")
            seen.add(key)
            units.append({**u, "outcomes": {q: u["outcomes"][q] for q in a.policies}})
    units.sort(key=lambda u: (u["seed"], str(u["bank"])))
    fps = {q: base["policy_fingerprints"][q] for q in a.policies}
    config = {**base, "policies": list(a.policies), "seeds": sorted(seeds),
              "policy_fingerprints": fps}  # fmt: skip
    merged = PairedResult(config, units)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    merged.to_json(out)
    print(f"{len(units)} units, policies {a.policies} -> {out}")
    return merged


if __name__ == "__main__":
    main()

"""OPD_PROTOCOL.md amendment 10c: fill an outcome cache with a record's teacher and released rows.

``wamopd eval --cache DIR`` then reuses those per-unit outcomes instead of rolling the two
reference policies out again; the cache's own check refuses any unit whose first observation
differs from the one the students' roll-outs see, so a record from a host whose scenes differ
cannot slip in, and it keys every outcome by the policy's fingerprint (weights and temperature),
so a record of other weights is never used: those policies are rolled out again. Whether the host also reproduces the roll-outs is what `host_check.py`
answers, on the students the new evaluation re-runs::

    .venv/bin/python experiments/releases_gen2/seed_cache.py \
        experiments/releases_gen2/DrawSVG-v1/controls/fixed \
        --release torchrl_wamopd/released/DrawSVG-v1 --cache runs/gen2/cache_DrawSVG-v1
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from torchrl_wamopd.evaluation.cache import OutcomeCache
from torchrl_wamopd.evaluation.result import PairedResult
from torchrl_wamopd.releases import Release


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("record_eval", type=Path, help="a `wamopd eval` folder (its paired.json)")
    p.add_argument("--release", required=True, help="the release the record evaluated")
    p.add_argument("--cache", type=Path, required=True, help="the cache folder to fill")
    p.add_argument("--policies", nargs="+", default=["teacher", "released"])
    args = p.parse_args(argv)
    record = PairedResult.from_json((args.record_eval / "paired.json").read_text())
    release = Release.load(args.release)
    cache = OutcomeCache.for_codec(args.cache, release.codec)
    stored = cache.add_result(record, args.policies)
    out = {"record": str(args.record_eval), "policies": args.policies, "outcomes_stored": stored}
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()

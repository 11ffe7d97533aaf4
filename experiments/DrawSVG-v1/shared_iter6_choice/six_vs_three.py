"""Descriptive: each shared_iter6 seed against its own 3-round shared_iter checkpoint.

Paired on the 160 held-out units of round 16's and round 18's reports, after checking
that their teacher and released outcomes agree unit by unit (the same host behaviour).

Usage: .venv/bin/python experiments/DrawSVG-v1/shared_iter6_choice/six_vs_three.py
"""

from pathlib import Path

from torchrl_wamopd.evaluation import PairedResult

RESULTS = Path(__file__).parents[3] / "docs" / "results"


def main() -> None:
    old = PairedResult.from_json(RESULTS / "drawsvg_shared_iter" / "paired.json")
    new = PairedResult.from_json(RESULTS / "drawsvg_shared_iter6" / "paired.json")
    key = {(u["seed"], u["bank"]): u for u in old.units}
    if sorted(key) != sorted((u["seed"], u["bank"]) for u in new.units):
        raise SystemExit("the two reports do not cover the same units")
    for p in ("teacher", "released"):
        same = all(
            key[u["seed"], u["bank"]]["outcomes"][p][f] == u["outcomes"][p][f]
            for u in new.units
            for f in ("success", "first_obs_sha256")
        )
        print(f"{p} identical per unit: {same}")
    # one result holding both: the 3-round checkpoints joined to the round-18 units, so
    # PairedResult.compare pairs them with the report's own bootstrap settings
    three = [f"shared_iter_s{s}" for s in (0, 1, 2)]
    both = PairedResult(
        {**new.config, "policies": new.policies + three},
        [
            {**u, "outcomes": {**u["outcomes"], **{q: key[u["seed"], u["bank"]]["outcomes"][q]
                                                  for q in three}}}
            for u in new.units
        ],
    )  # fmt: skip
    for s in (0, 1, 2):
        c = both.compare(f"shared_iter6_s{s}", reference=f"shared_iter_s{s}")
        n = c["n_units"]
        print(
            f"seed {s}: 3 rounds {round(c['reference_rate'] * n)}/{n}, "
            f"6 rounds {round(c['rate'] * n)}/{n}, {100 * c['difference']:+.1f} pp, "
            f"won/lost {c['discordant_better']}/{c['discordant_worse']}, "
            f"exact McNemar p={c['mcnemar_p']:.3g}, "
            f"95 % CI [{100 * c['ci_low']:+.1f}, {100 * c['ci_high']:+.1f}] pp"
        )


if __name__ == "__main__":
    main()

"""Exact small-sample statistics and the report layer of the paired evaluation."""

import itertools
import json
import math

import numpy as np
import pytest

from torchrl_wamopd.evaluation import (
    PairedResult,
    binomial_cdf,
    clopper_pearson,
    mcnemar_exact,
    paired_bootstrap_ci,
    plot_plan_strip,
)


def _exact_mcnemar_by_hand(b: int, c: int) -> float:
    # Independent of the implementation: enumerate both tails of Bin(b + c, 1/2)
    # and keep every outcome at most as probable as the observed one.
    n = b + c
    if n == 0:
        return 1.0
    probs = [math.comb(n, k) / 2**n for k in range(n + 1)]
    observed = probs[b]
    return min(1.0, sum(p for p in probs if p <= observed * (1 + 1e-12)))


@pytest.mark.parametrize("b,c", [(7, 0), (0, 7), (3, 1), (5, 5), (1, 0), (9, 2), (0, 0)])
def test_mcnemar_matches_exact_binomial(b, c):
    concordant_ss, concordant_ff = 2, 3
    ref = [0] * b + [1] * c + [1] * concordant_ss + [0] * concordant_ff
    oth = [1] * b + [0] * c + [1] * concordant_ss + [0] * concordant_ff
    assert mcnemar_exact(ref, oth) == pytest.approx(_exact_mcnemar_by_hand(b, c), rel=1e-12)


def test_mcnemar_paper_case_and_identical():
    # Handover Mic: 0/12 -> 7/12, all 7 discordant pairs in favour: p = 2 / 2**7.
    assert mcnemar_exact([0] * 12, [1] * 7 + [0] * 5) == 2 / 2**7
    same = [1, 0, 1, 1, 0, 0]
    assert mcnemar_exact(same, same) == 1.0
    with pytest.raises(ValueError, match="length"):
        mcnemar_exact([0, 1], [0])
    with pytest.raises(ValueError, match=r"other\[0\]"):
        mcnemar_exact([0], [2])


def test_binomial_cdf_brute_force():
    for n, p in itertools.product([0, 1, 5, 12], [0.1, 0.5, 0.73]):
        for k in range(n + 1):
            brute = sum(math.comb(n, i) * p**i * (1 - p) ** (n - i) for i in range(k + 1))
            assert binomial_cdf(k, n, p) == pytest.approx(brute, abs=1e-12)


def test_clopper_pearson_tails():
    n = 12
    for k in range(n + 1):
        lo, hi = clopper_pearson(k, n)
        assert 0.0 <= lo <= k / n <= hi <= 1.0
        if k > 0:  # P(X >= k | lo) = 2.5%
            assert 1 - binomial_cdf(k - 1, n, lo) == pytest.approx(0.025, abs=1e-6)
        if k < n:  # P(X <= k | hi) = 2.5%
            assert binomial_cdf(k, n, hi) == pytest.approx(0.025, abs=1e-6)


def test_bootstrap_seeded_and_clustered():
    ref = [0, 0, 1, 0, 0, 1, 0, 0, 0, 1, 0, 0]
    oth = [1, 1, 1, 0, 1, 1, 0, 0, 1, 1, 0, 1]
    seeds = [s for s in range(6) for _ in range(2)]
    a = paired_bootstrap_ci(ref, oth, clusters=seeds, num_resamples=2000, seed=1)
    b = paired_bootstrap_ci(ref, oth, clusters=seeds, num_resamples=2000, seed=1)
    assert a == b
    diff = (sum(oth) - sum(ref)) / len(ref)
    assert a[0] <= diff <= a[1]
    # Clustering by scene can only widen the plausible range here (fewer, coarser draws).
    u = paired_bootstrap_ci(ref, oth, num_resamples=2000, seed=1)
    assert u[0] <= diff <= u[1]
    with pytest.raises(ValueError, match="clusters"):
        paired_bootstrap_ci(ref, oth, clusters=[0], seed=0)


def _paper_like_result() -> PairedResult:
    units = []
    for task, ref_succ, opd_succ in [
        ("HandoverMic", set(), {0, 1, 2, 3, 4, 5, 6}),
        ("PutObjectCabinet", {0, 1}, {0, 1, 2, 3}),
    ]:
        for i, (seed, bank) in enumerate(itertools.product(range(6), range(2))):
            units.append(
                {
                    "task": task,
                    "seed": seed,
                    "bank": bank,
                    "outcomes": {
                        "released": {"success": i in ref_succ, "progress": None, "return": 0.0},
                        "opd": {"success": i in opd_succ, "progress": 0.5, "return": 1.0},
                    },
                }
            )
    config = {
        "tasks": ["HandoverMic", "PutObjectCabinet"],
        "policies": ["released", "opd"],
        "reference": "released",
        "bootstrap": {"seed": 0, "num_resamples": 2000},
    }
    return PairedResult(config, units)


def test_report_table_json_plot(tmp_path):
    r = _paper_like_result()
    assert r.success_rate("opd", task="HandoverMic") == pytest.approx(7 / 12)
    with pytest.raises(ValueError, match="task="):
        r.success_rate("opd")  # tasks are never pooled
    md = r.to_markdown()
    assert "| Task | released | opd | Improvement | Units |" in md
    assert (
        "| HandoverMic | 0.0% (0/12) | **58.3%** (7/12) | +58.3 pp | 12 (6 seeds x 2 banks) |" in md
    )
    assert "+16.7 pp" in md
    c = r.compare("opd", task="HandoverMic")
    assert (c["discordant_better"], c["discordant_worse"]) == (7, 0)
    assert c["mcnemar_p"] == 2 / 2**7
    assert c["ci_low"] <= c["difference"] <= c["ci_high"]

    path = tmp_path / "res.json"
    r.to_json(path)
    data = json.loads(path.read_text())
    assert data["schema"] == "torchrl_wamopd.paired_evaluation/v1"
    assert set(data) == {"schema", "config", "units", "summary"}
    back = PairedResult.from_json(path)
    assert back.to_markdown() == md
    assert back.summary() == r.summary()

    png = r.plot(tmp_path / "bars.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    one = PairedResult(
        {**r.config, "tasks": ["HandoverMic"]},
        [u for u in r.units if u["task"] == "HandoverMic"],
    )
    two = PairedResult(
        {**r.config, "tasks": ["PutObjectCabinet"]},
        [u for u in r.units if u["task"] == "PutObjectCabinet"],
    )
    assert PairedResult.concat([one, two]).summary() == r.summary()
    with pytest.raises(ValueError, match="more than one"):
        PairedResult.concat([one, one])
    with pytest.raises(KeyError, match="reference"):
        PairedResult({**r.config, "reference": "nope"}, r.units)


def test_plan_strip(tmp_path):
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 255, size=(5, 16, 16, 3), dtype=np.uint8)
    rows = {"student plan": frames, "teacher plan": frames[::-1].copy(), "real next frame": frames}
    p = plot_plan_strip(rows, tmp_path / "strip.png", title="PickCube seed 0 bank 1")
    assert p.read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(TypeError, match="uint8"):
        plot_plan_strip({"a": frames.astype(np.float32)}, tmp_path / "x.png")
    with pytest.raises(ValueError, match="share"):
        plot_plan_strip({"a": frames, "b": frames[:3]}, tmp_path / "x.png")


def test_seed_mean_difference_mean_ci_and_sign_flip():
    from torchrl_wamopd.evaluation.statistics import seed_mean_difference

    # 8 scenes x 2 banks; the reference fails everywhere, seed runs succeed on 3/4 and 1/2
    clusters = [s for s in range(8) for _ in (0, 1)]
    ref = [0] * 16
    a = [1, 1, 1, 0] * 4
    b = [1, 0] * 8
    r = seed_mean_difference(ref, [a, b], clusters=clusters, num_resamples=2000, seed=3)
    assert r["difference"] == pytest.approx((12 + 8) / 2 / 16)
    assert r["mean_other"] == pytest.approx(0.625) and r["units"] == 16
    assert r["ci_low"] <= r["difference"] <= r["ci_high"]
    # every scene gains: only the all-plus sign pattern (and its mirror) is as extreme
    assert r["sign_flip_p"] < 0.02
    assert seed_mean_difference(ref, [a, b], clusters=clusters, num_resamples=2000, seed=3) == r
    # no difference anywhere: p = 1 and a zero-width CI at 0
    same = seed_mean_difference(a, [a, a], clusters=clusters, num_resamples=500)
    assert (same["difference"], same["ci_low"], same["ci_high"], same["sign_flip_p"]) == (
        0.0, 0.0, 0.0, 1.0
    )  # fmt: skip
    # a reference method with several seeds: its per-unit mean is the reference
    two = seed_mean_difference([a, b], [ref], clusters=clusters, num_resamples=500)
    assert two["difference"] == pytest.approx(-r["difference"])
    assert two["mean_other"] == pytest.approx(0.0)
    with pytest.raises(ValueError, match="reference runs differ in length"):
        seed_mean_difference([a, b[:-1]], [ref], clusters=clusters)
    with pytest.raises(ValueError, match=r"others \[1\]"):
        seed_mean_difference(ref, [a, b[:-1]], clusters=clusters)
    with pytest.raises(ValueError, match="at least one run"):
        seed_mean_difference(ref, [], clusters=clusters)

"""ManiSkill's success_once / success_at_end in PairedResult (JSON and Markdown)."""

import json

import pytest

from torchrl_wamopd.evaluation import PairedResult, PairedSpec, paired_evaluate


def _units():
    # policy "a": success once on seeds 0, 1, still at the end only on seed 0
    return [
        {"task": "T", "seed": s, "bank": 0, "outcomes": {
            "a": {"success": s < 2, "success_once": s < 2, "success_at_end": s < 1},
            "old": {"success": s == 2}}}  # a file from before the metrics: no entries
        for s in range(4)
    ]  # fmt: skip


def test_rates_json_and_markdown_from_units(tmp_path):
    r = PairedResult({"policies": ["a", "old"]}, _units())
    pol = r.summary()["T"]["policies"]
    assert pol["a"]["success_once_rate"] == 0.5 and pol["a"]["success_at_end_rate"] == 0.25
    assert pol["old"]["success_once_rate"] is None and pol["old"]["success_at_end_rate"] is None
    md = r.to_markdown()
    assert "| Task | Policy | success_once | success_at_end |" in md
    assert "| T | a | 50.0% (2/4) | 25.0% (1/4) |" in md
    assert "| T | old | n/a | n/a |" in md
    r.to_json(tmp_path / "r.json")
    data = json.loads((tmp_path / "r.json").read_text())
    assert data["summary"]["T"]["policies"]["a"]["success_at_end_rate"] == 0.25
    assert PairedResult.from_json(tmp_path / "r.json").to_markdown() == md


@pytest.mark.slow
def test_success_metrics_of_a_tiny_real_evaluation():
    """Released PushCube-v1 pair on 2 held-out scenes: per-unit metrics match the steps."""
    from torchrl_wamopd.releases import Release
    from torchrl_wamopd.transforms import make_wam_env

    rel = Release.load("PushCube-v1")
    student, codec = rel.student, rel.codec
    limit = 20

    def env_fn():
        return make_wam_env("PushCube-v1", codec=codec, config=student.config,
                            max_macro_steps=limit)  # fmt: skip

    flags = {}

    def on_step(*, seed, policy, td, **_):
        flags.setdefault((seed, policy), []).append(bool(td.get(("next", "info", "success"))))

    spec = PairedSpec(env_fn, task="PushCube-v1", seeds=[1_000_000, 1_000_001], noise_banks=[0],
                      max_macro_steps=limit, progress_bar=False, bootstrap_resamples=1)  # fmt: skip
    res = paired_evaluate({"teacher": rel.policy("teacher"), "released": rel.policy()}, spec,
                          on_step=on_step)  # fmt: skip
    seen = set()
    for u in res.units:
        for p, o in u["outcomes"].items():
            f = flags[(u["seed"], p)]
            assert len(f) == o["macro_steps"]
            assert o["success_once"] == any(f) == o["success"]
            assert o["success_once"] >= o["success_at_end"]
            # ManiSkill ends an episode on success: it is still a success at its end
            assert o["success_at_end"] == f[-1]
            assert o["macro_steps"] < limit or not o["success_once"]
            seen.add(o["success_once"])
    # both kinds of episode (measured at the card temperatures: the student fails 1000000)
    assert seen == {True, False}
    pol = res.summary()["PushCube-v1"]["policies"]
    md = res.to_markdown()
    for p in ("teacher", "released"):
        once = [u["outcomes"][p]["success_once"] for u in res.units]
        end = [u["outcomes"][p]["success_at_end"] for u in res.units]
        assert pol[p]["success_once_rate"] == sum(once) / 2
        assert pol[p]["success_at_end_rate"] == sum(end) / 2
        cell = lambda v: f"{100 * sum(v) / 2:.1f}% ({sum(v)}/2)"  # noqa: E731
        assert f"| PushCube-v1 | {p} | {cell(once)} | {cell(end)} |" in md

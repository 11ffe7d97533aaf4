"""Cached outcomes of unchanged policies equal a full paired evaluation, on real ManiSkill."""

import json

import pytest
import torch
from tensordict.nn import TensorDictModule

from torchrl_wamopd.envs import ManiSkillEnv
from torchrl_wamopd.evaluation import PairedSpec, paired_evaluate
from torchrl_wamopd.evaluation.cache import OutcomeCache

CHUNK, OBS_DIM, ACT_DIM = 4, 35, 8
SEEDS, BANKS = [0, 1], [0]


def _env_fn():
    return ManiSkillEnv("PushCube-v1", obs_mode="state", action_chunk=CHUNK)


class _Counted(torch.nn.Module):
    """Deterministic tanh(W obs) chunk policy that counts its calls."""

    def __init__(self, seed: int):
        super().__init__()
        g = torch.Generator().manual_seed(seed)
        self.weight = torch.nn.Parameter(0.3 * torch.randn(CHUNK * ACT_DIM, OBS_DIM, generator=g))
        self.calls = 0

    def forward(self, obs):
        self.calls += 1
        return torch.tanh(obs @ self.weight.T).reshape(*obs.shape[:-1], CHUNK, ACT_DIM)


def _policy(seed):
    return TensorDictModule(_Counted(seed), ["observation"], ["action"])


def _strip(res):
    return [
        {p: {k: v for k, v in o.items() if k != "wall_s"} for p, o in u["outcomes"].items()}
        for u in res.units
    ]


KW = dict(task="PushCube-v1", seeds=SEEDS, noise_banks=BANKS, max_macro_steps=2,
          progress_bar=False)  # fmt: skip


def _full(policies, **kw):
    return paired_evaluate(policies, PairedSpec(_env_fn, **kw))


def _cached(policies, *, cache, cached, **kw):
    """The outcome-cache path of paired_evaluate: ``cache`` in the spec, ``cached`` per call."""
    return paired_evaluate(policies, PairedSpec(_env_fn, cache=cache, **kw), cached=cached)


def test_cached_policies_are_not_rerun_and_give_the_full_run(tmp_path):
    ref, new = _policy(0), _policy(1)
    full = _full({"released": ref, "opd": new}, **KW)
    cache = OutcomeCache(tmp_path / "cache", env_key="state")
    first = _cached({"released": ref, "opd": new}, cache=cache, cached=["released"], **KW)
    assert first.config["cached"] == []
    assert _strip(first) == _strip(full)
    calls = ref.module.calls
    # a second comparison with another variant: the released policy is not called again
    other = _policy(2)
    second = _cached(
        {"released": ref, "opd2": other},
        cache=OutcomeCache(tmp_path / "cache", env_key="state"),
        cached=["released"],
        **KW,
    )
    assert ref.module.calls == calls and other.module.calls > 0
    assert second.config["cached"] == ["released"]
    assert [u["released"] for u in _strip(second)] == [u["released"] for u in _strip(full)]
    assert second.compare("opd2", reference="released")["n_units"] == len(SEEDS) * len(BANKS)
    # other settings are other keys: nothing is reused for a longer episode cap
    third = _cached(
        {"released": ref, "opd": new},
        cache=cache,
        cached=["released"],
        **{**KW, "max_macro_steps": 3},
    )
    assert third.config["cached"] == []


def test_a_partly_cached_baseline_runs_only_on_the_scenes_it_lacks(tmp_path):
    ref, teacher = _policy(0), _policy(3)
    full = _full({"teacher": teacher, "released": ref}, **KW)
    full_calls = ref.module.calls  # both scenes
    cache = OutcomeCache(tmp_path / "cache")
    both = {"teacher": teacher, "released": ref}
    _cached(both, cache=cache, cached=["teacher", "released"], **{**KW, "seeds": SEEDS[:1]})
    first_scene = ref.module.calls - full_calls
    calls = ref.module.calls
    extended = _cached(
        both, cache=OutcomeCache(tmp_path / "cache"), cached=["teacher", "released"], **KW
    )
    # only the second scene ran
    assert 0 < ref.module.calls - calls == full_calls - first_scene
    calls = ref.module.calls
    assert _strip(extended) == _strip(full)
    # now the whole grid is cached: nothing runs
    again = _cached(
        both, cache=OutcomeCache(tmp_path / "cache"), cached=["teacher", "released"], **KW
    )
    assert ref.module.calls == calls and again.config["cached"] == ["teacher", "released"]


def test_a_cache_from_another_env_is_refused(tmp_path):
    ref, new = _policy(0), _policy(1)
    cache = OutcomeCache(tmp_path / "cache")
    _cached({"released": ref, "opd": new}, cache=cache, cached=["released"], **KW)
    [f] = list((tmp_path / "cache" / "PushCube-v1").glob("*.json"))
    data = json.loads(f.read_text())
    for v in data.values():
        v["first_obs_sha256"] = "0" * 64
    f.write_text(json.dumps(data))
    with pytest.raises(ValueError, match="another first observation"):
        _cached(
            {"released": ref, "opd": new},
            cache=OutcomeCache(tmp_path / "cache"),
            cached=["released"],
            **KW,
        )


def test_bad_cached_names():
    with pytest.raises(KeyError, match="teacher"):
        _cached({"released": _policy(0)}, cache=OutcomeCache("/tmp/x"), cached=["teacher"], **KW)


@pytest.mark.slow
def test_eval_cli_reuses_the_reference_outcomes(tmp_path):
    """`wamopd eval --cache DIR`: the second run takes teacher and released from DIR."""
    from torchrl_wamopd.cli import main

    argv = ["eval", "--task", "PushCube-v1", "--seeds", "1", "--banks", "0",
            "--max-macro-steps", "2", "--cache", str(tmp_path / "cache")]  # fmt: skip
    assert main([*argv, "--out", str(tmp_path / "a")]) == 0
    assert main([*argv, "--out", str(tmp_path / "b")]) == 0
    a, b = (json.loads((tmp_path / d / "paired.json").read_text()) for d in "ab")
    assert a["config"]["cached"] == [] and b["config"]["cached"] == ["teacher", "released"]
    assert a["units"] == b["units"]
    # the models that ran wrote a resumable file; the all-cached second run ran nothing
    assert (tmp_path / "a" / "paired_run.json").is_file()
    assert not (tmp_path / "b" / "paired_run.json").exists()


def test_eval_cli_noise_scales_add_the_students_at_their_temperatures(tmp_path):
    """`wamopd eval --split screening --noise-scales 1 0`: the released student at its card
    temperature plus one ``released@S`` entry per other scale, on a screening scene, each
    acting differently, and ``temperatures.json`` with its successes by scale and the
    rule's choice."""
    from torchrl_wamopd.cli import main
    from torchrl_wamopd.releases import Release

    card_scale = Release.load("PushCube-v1").noise_scale("student")
    argv = ["eval", "--task", "PushCube-v1", "--split", "screening", "--first-seed", "100",
            "--seeds", "1", "--banks", "0", "--max-macro-steps", "2", "--noise-scales", "1",
            "0", "--out", str(tmp_path)]  # fmt: skip
    assert main(argv) == 0
    (unit,) = json.loads((tmp_path / "paired.json").read_text())["units"]
    assert unit["seed"] == 900100
    out = unit["outcomes"]
    scales = sorted({card_scale, 1.0, 0.0}, reverse=True)
    name = {s: "released" if s == card_scale else f"released@{s:g}" for s in scales}
    assert list(out) == ["teacher", "released", *(name[s] for s in scales if s != card_scale)]
    for s in scales:
        assert out[name[s]]["first_obs_sha256"] == out["released"]["first_obs_sha256"]
    assert out[name[0.0]]["return"] != out[name[1.0]]["return"]
    assert json.loads((tmp_path / "command.json").read_text())["noise_scales"] == [1.0, 0.0]
    temps = json.loads((tmp_path / "temperatures.json").read_text())
    wins = {s: int(out[name[s]]["success"]) for s in scales}
    assert temps["split"] == "screening"
    assert temps["students"]["released"]["successes"] == {f"{s:g}": w for s, w in wins.items()}
    assert temps["students"]["released"]["chosen"] == max(wins, key=lambda s: (wins[s], s))

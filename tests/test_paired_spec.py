"""``paired_evaluate(policies, spec, ...)``: a small signature, one path, a checked spec."""

import inspect
from dataclasses import FrozenInstanceError, replace

import pytest
import torch

import torchrl_wamopd.evaluation as evaluation
import torchrl_wamopd.evaluation.cache as cache_module
import torchrl_wamopd.workflows as workflows
from torchrl_wamopd.evaluation import PairedSpec, paired_evaluate
from torchrl_wamopd.evaluation.cache import OutcomeCache


def _env_fn():
    raise AssertionError("no env is built when the call is refused")


SPEC = PairedSpec(_env_fn, task="PushCube-v1", seeds=[0, 1], noise_banks=[0])


def test_paired_evaluate_takes_at_most_eight_parameters():
    params = inspect.signature(paired_evaluate).parameters
    assert len(params) <= 8, list(params)
    assert list(params)[:2] == ["policies", "spec"]
    # everything after the spec is keyword-only
    assert all(p.kind is p.KEYWORD_ONLY for p in list(params.values())[2:])


@pytest.mark.parametrize(
    ("module", "name"),
    [
        (evaluation, "cached_paired_evaluate"),
        (evaluation, "evaluate_and_report"),
        (cache_module, "cached_paired_evaluate"),
        (workflows, "evaluate_models"),
        (workflows, "_evaluate_cached"),
    ],
)
def test_the_old_wrappers_are_gone(module, name):
    assert not hasattr(module, name)
    assert name not in getattr(module, "__all__", ())


def test_the_spec_is_frozen_and_normalised():
    spec = PairedSpec(_env_fn, seeds=range(3), noise_banks=[0, 1], noise_scales={"a": 0})
    assert spec.seeds == (0, 1, 2) and spec.noise_banks == (0, 1)
    assert spec.noise_scales == {"a": 0.0}
    with pytest.raises(FrozenInstanceError):
        spec.seeds = (4,)
    assert "PairedSpec" in evaluation.__all__


@pytest.mark.parametrize(
    ("fields", "error", "match"),
    [
        ({"seeds": []}, ValueError, r"PairedSpec\.seeds must be non-empty and distinct"),
        ({"seeds": [3, 3]}, ValueError, r"PairedSpec\.seeds must be non-empty and distinct"),
        ({"seeds": ["a"]}, TypeError, r"PairedSpec\.seeds must be ints"),
        ({"seeds": "012"}, TypeError, r"PairedSpec\.seeds must be a sequence"),
        ({"noise_banks": []}, ValueError, r"PairedSpec\.noise_banks must be non-empty"),
        ({"num_workers": -1}, ValueError, r"PairedSpec\.num_workers must be >= 1, got -1"),
        ({"num_workers": 2.0}, TypeError, r"PairedSpec\.num_workers must be an int"),
        ({"num_workers": 2}, ValueError, r"backend='serial'.*num_workers=2"),
        ({"backend": "threads"}, ValueError, r"PairedSpec\.backend must be one of .*'threads'"),
        ({"noise_scales": [0.5]}, TypeError, r"PairedSpec\.noise_scales must be a mapping"),
        ({"noise_scales": 0.5}, TypeError, r"PairedSpec\.noise_scales must be a mapping"),
        ({"noise_scales": {"opd": "hot"}}, TypeError, r"PairedSpec\.noise_scales\['opd'\]"),
        ({"noise_scales": {"opd": -1.0}}, ValueError, r"PairedSpec\.noise_scales\['opd'\]"),
        ({"max_macro_steps": 0}, ValueError, r"PairedSpec\.max_macro_steps must be >= 1"),
        ({"num_threads": 0}, ValueError, r"PairedSpec\.num_threads must be >= 1"),
        ({"fresh_scene": 1}, TypeError, r"PairedSpec\.fresh_scene must be a bool"),
        ({"bootstrap_cluster": "scene"}, ValueError, r"PairedSpec\.bootstrap_cluster"),
        ({"bootstrap_resamples": 0}, ValueError, r"PairedSpec\.bootstrap_resamples"),
        ({"task": None, "cache": OutcomeCache("/tmp/x")}, ValueError, r"PairedSpec\.cache needs"),
        ({"cache": "outputs/cache"}, TypeError, r"PairedSpec\.cache must be an OutcomeCache"),
        ({"env_fn": {"PushCube-v1": _env_fn}}, ValueError, r"PairedSpec\.task"),
        ({"env_fn": "PushCube-v1"}, TypeError, r"PairedSpec\.env_fn must be callable"),
        ({"reset_fn": 3}, TypeError, r"PairedSpec\.reset_fn must be callable"),
    ],
)
def test_the_spec_names_a_bad_field(fields, error, match):
    with pytest.raises(error, match=match):
        replace(SPEC, **fields)


def test_noise_scales_name_bare_models_only():
    linear = torch.nn.Linear(2, 2)
    with pytest.raises(ValueError, match=r"PairedSpec\.noise_scales names \['opd'\]"):
        replace(SPEC, noise_scales={"opd": 0.5}).policies({"released": linear})
    with pytest.raises(ValueError, match=r"noise_scales\['released'\].*Linear"):
        replace(SPEC, noise_scales={"released": 0.5}).policies({"released": linear})


def test_bare_models_run_as_wam_policies_at_their_scales():
    from torchrl_wamopd.models import WAMConfig
    from torchrl_wamopd.modules import WAMPolicy, WorldActionModel

    cfg = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=4, action_dim=8,
                    latent_channels=8, latent_size=8, proprio_dim=18, patch_size=4)  # fmt: skip
    model = WorldActionModel(cfg, sampler="consistency")
    ran = replace(SPEC, noise_scales={"cold": 0.0}).policies({"warm": model, "cold": model})
    assert all(isinstance(p, WAMPolicy) and p.model is model for p in ran.values())
    assert (ran["warm"].noise_scale, ran["cold"].noise_scale) == (1.0, 0.0)


def test_refused_calls_build_no_env(tmp_path):
    pol = {"released": torch.nn.Linear(2, 2)}
    with pytest.raises(TypeError, match="PairedSpec"):
        paired_evaluate(pol, {"seeds": [0]})
    with pytest.raises(ValueError, match="at least one policy"):
        paired_evaluate({}, SPEC)
    with pytest.raises(ValueError, match=r"cached=\['released'\] needs an outcome cache"):
        paired_evaluate(pol, SPEC, cached=["released"])
    cached = replace(SPEC, cache=OutcomeCache(tmp_path))
    with pytest.raises(ValueError, match="does not take on_step"):
        paired_evaluate(pol, cached, cached=["released"], on_step=lambda **kw: None)
    with pytest.raises(KeyError, match="teacher"):
        paired_evaluate(pol, cached, cached=["teacher"])
    with pytest.raises(ValueError, match="on_step"):
        paired_evaluate(pol, replace(SPEC, backend="process", num_workers=2), on_step=print)
    with pytest.raises(KeyError, match="reference 'teacher'"):
        paired_evaluate(pol, SPEC, reference="teacher")

"""Evaluation and comparison: specs, policies, statistics, selection, caches, reports."""

from __future__ import annotations

import json
import math

import torch
from _harness import case, fresh_state_env, tmp, write
from tensordict.nn import TensorDictModule


def env_fn():
    return fresh_state_env(action_chunk=2, max_episode_steps=2)


def hold(chunk=2, dim=8):
    class Hold(torch.nn.Module):
        def forward(self, proprio):
            return proprio.new_zeros(*proprio.shape[:-1], chunk, dim)

    return TensorDictModule(Hold(), in_keys=["proprio"], out_keys=["action"])


def spec(**kw):
    from torchrl_wamopd.evaluation import PairedSpec

    base = dict(seeds=[1_000_000], noise_banks=[0], task="PushCube-v1", max_macro_steps=1)
    return PairedSpec(env_fn, **{**base, **kw})


# -- PairedSpec ------------------------------------------------------------------------------
@case("eval", "seeds")
def spec_no_seeds():
    spec(seeds=[])


@case("eval", "noise_banks")
def spec_bank_float():
    spec(noise_banks=[0.5])


@case("eval", "backend")
def spec_unknown_backend():
    spec(backend="dask")


@case("eval", "num_workers", "serial")
def spec_serial_with_workers():
    spec(backend="serial", num_workers=4)


@case("eval", "start_method", "fork")
def spec_fork_start_method():
    spec(backend="process", num_workers=2, start_method="fork")


@case("eval", "noise_scales")
def spec_noise_scales_not_mapping():
    spec(noise_scales=[0.5])


@case("eval", "max_macro_steps")
def spec_zero_macro_steps():
    spec(max_macro_steps=0)


@case("eval", "num_threads")
def spec_zero_threads():
    spec(num_threads=0)


@case("eval", "env_fn")
def spec_env_fn_not_callable():
    from torchrl_wamopd.evaluation import PairedSpec

    PairedSpec("PushCube-v1", seeds=[1_000_000], noise_banks=[0])


# -- paired_evaluate ---------------------------------------------------------------------------
@case("eval", "policies", "policy")
def evaluate_no_policies():
    from torchrl_wamopd.evaluation import paired_evaluate

    paired_evaluate({}, spec())


@case("eval", "reference", "ghost")
def evaluate_reference_not_a_policy():
    from torchrl_wamopd.evaluation import paired_evaluate

    paired_evaluate({"a": hold()}, spec(), reference="ghost")


@case("eval", "cached", "ghost")
def evaluate_cached_not_a_policy():
    from torchrl_wamopd.evaluation import paired_evaluate

    paired_evaluate({"a": hold()}, spec(), cached=["ghost"])


@case("eval", "policy", "notapolicy", "callable")
def evaluate_policy_not_callable():
    from torchrl_wamopd.evaluation import paired_evaluate

    paired_evaluate({"notapolicy": 42}, spec())


@case("eval", "action", "hold5")
def evaluate_policy_writes_wrong_action_shape():
    """A policy whose chunk does not fit the env (A = 5 instead of 8)."""
    from torchrl_wamopd.evaluation import paired_evaluate

    paired_evaluate({"hold5": hold(dim=5)}, spec())


@case("eval", "out_path", "results.json")
def evaluate_out_path_is_directory():
    from torchrl_wamopd.evaluation import paired_evaluate

    d = tmp() / "results.json"
    d.mkdir()
    paired_evaluate({"a": hold()}, spec(), out_path=d)


@case("eval", "policy_ids", "ghost")
def evaluate_policy_ids_unknown_name():
    from torchrl_wamopd.evaluation import paired_evaluate

    paired_evaluate({"a": hold()}, spec(), policy_ids={"ghost": "x"})


# -- statistics ---------------------------------------------------------------------------------
@case("eval", "length", "reference", "other")
def mcnemar_unequal_lengths():
    from torchrl_wamopd.evaluation import mcnemar_exact

    mcnemar_exact([True, False], [True])


@case("eval", "successes", "n")
def clopper_pearson_successes_above_n():
    from torchrl_wamopd.evaluation import clopper_pearson

    clopper_pearson(5, 3)


@case("eval", "confidence")
def clopper_pearson_confidence_one():
    from torchrl_wamopd.evaluation import clopper_pearson

    clopper_pearson(1, 3, confidence=1.0)


@case("eval", "clusters")
def bootstrap_clusters_wrong_length():
    from torchrl_wamopd.evaluation import paired_bootstrap_ci

    paired_bootstrap_ci([1, 0, 1], [0, 0, 1], clusters=[0, 1], seed=0)


@case("eval", "num_resamples")
def bootstrap_zero_resamples():
    from torchrl_wamopd.evaluation import paired_bootstrap_ci

    paired_bootstrap_ci([1, 0], [0, 1], num_resamples=0, seed=0)


@case("eval", "reference", "other", "bool")
def bootstrap_outcomes_not_binary():
    from torchrl_wamopd.evaluation import paired_bootstrap_ci

    paired_bootstrap_ci([0.3, 2.0], [1, 0], seed=0)


@case("eval", "p")
def binomial_cdf_p_out_of_range():
    from torchrl_wamopd.evaluation import binomial_cdf

    binomial_cdf(1, 3, p=1.5)


@case("eval", "successes", "noise_scale", "scale")
def choose_noise_scale_empty():
    from torchrl_wamopd.evaluation import choose_noise_scale

    choose_noise_scale({})


@case("eval", "scale", "nan", "successes")
def choose_noise_scale_nan_key():
    from torchrl_wamopd.evaluation import choose_noise_scale

    choose_noise_scale({math.nan: 3, 1.0: 2})


@case("eval", "candidates", "candidate")
def select_checkpoint_no_candidates():
    from torchrl_wamopd.evaluation import select_checkpoint

    select_checkpoint([])


@case("eval", "name", "step_1")
def select_checkpoint_duplicate_names():
    from torchrl_wamopd.evaluation import select_checkpoint

    c = {"name": "step_1", "action_disagreement": 0.1}
    select_checkpoint([c, dict(c)])


@case("eval", "action_disagreement", "disagreement")
def select_checkpoint_mapping_missing_field():
    from torchrl_wamopd.evaluation import select_checkpoint

    select_checkpoint([{"name": "step_1"}])


@case("eval", "env_key")
def outcome_cache_env_key_not_string():
    from torchrl_wamopd.evaluation.cache import OutcomeCache

    OutcomeCache(tmp(), env_key=None)


@case("eval", "PushCube-v1", "cache", ".json")
def outcome_cache_torn_file():
    """A torn cache file is refused naming it (or ignored), never silently half-read."""
    from torchrl_wamopd.evaluation.cache import OutcomeCache

    root = tmp()
    cache = OutcomeCache(root, env_key="k")
    key = cache.unit_key(1_000_000, 0, {})
    cache.put("PushCube-v1", "abc", {key: {"success": True}})
    for f in root.rglob("*.json"):
        write(f, f.read_text()[:-7])
    got = OutcomeCache(root, env_key="k").get("PushCube-v1", "abc", key)
    return "clear" if got is None else None


@case("eval", "seeds")
def spec_negative_seed():
    """A negative scene seed is refused by the spec, not by numpy inside the env."""
    from torchrl_wamopd.evaluation import paired_evaluate

    paired_evaluate({"a": hold()}, spec(seeds=[-1]))


@case("eval", "frames")
def to_uint8_frames_wrong_rank():
    from torchrl_wamopd.evaluation import to_uint8_frames

    to_uint8_frames(torch.zeros(5))


@case("eval", "out", "report")
def write_report_wrong_result_type():
    from torchrl_wamopd.evaluation import write_report

    write_report({"units": []}, tmp())


@case("eval", "paired.json", "policies")
def paired_result_policies_wrong_type():
    from torchrl_wamopd.evaluation import PairedResult

    f = write(tmp() / "paired.json", json.dumps({"policies": "a", "units": []}))
    PairedResult.from_json(f)


@case("eval", "points")
def compare_log_budgets_zero_points():
    from torchrl_wamopd.compare import log_budgets

    log_budgets(1000, 0, step=100)


@case("eval", "max_frames")
def compare_log_budgets_negative_total():
    from torchrl_wamopd.compare import log_budgets

    log_budgets(-10, 3, step=100)


@case("eval", "target")
def steps_to_reach_target_above_one():
    from torchrl_wamopd.compare import steps_to_reach

    steps_to_reach([{"env_steps": 100, "success_rate": 0.5}], 1.5)


@case("eval", "points", "env_steps", "success_rate")
def steps_to_reach_points_missing_field():
    from torchrl_wamopd.compare import steps_to_reach

    steps_to_reach([{"steps": 100, "success_rate": 0.5}], 0.4)

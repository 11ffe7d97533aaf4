"""Regression tests of the fixes made after the independent campaign (issue 44, second pass).

Each test feeds one bad input found by ``experiments/hardening_campaign2`` and asserts the
error's type and that its message names the culprit. All but the env-misuse test (one
state-mode PushCube-v1 env) run without the simulator.
"""

from __future__ import annotations

import json
import math
import shutil

import pytest
import torch
from tensordict import TensorDict

from torchrl_wamopd.evaluation import PairedSpec, binomial_cdf
from torchrl_wamopd.models import CodecConfig, FrameAutoencoder, WAMConfig
from torchrl_wamopd.modules import LockedNoiseBank, WAMPolicy, WorldActionModel
from torchrl_wamopd.objectives import OPDLoss, WAMFlowMatchingLoss
from torchrl_wamopd.transforms import EncodeFrames, WAMHistory
from torchrl_wamopd.utils import screening_seeds
from torchrl_wamopd.utils.checks import check_tensor

CFG = WAMConfig(num_blocks=1, width=16, num_heads=2, history=2, chunk=2, action_dim=3,
                latent_channels=2, latent_size=4, proprio_dim=4, task_cond_dim=3, patch_size=2)  # fmt: skip


def _td(b=3, **replace):
    data = {
        ("history", "latents"): torch.randn(b, 2, 2, 4, 4),
        ("history", "actions"): torch.zeros(b, 2, 2, 3),
        ("history", "mask"): torch.ones(b, 2, dtype=torch.bool),
        "proprio": torch.randn(b, 4),
        "task_cond": torch.zeros(b, 3),
    }
    data.update({tuple(k.split("__")) if "__" in k else k: v for k, v in replace.items()})
    return TensorDict(data, [b])


def _model(sampler="consistency"):
    return WorldActionModel(CFG, sampler=sampler, video_steps=1, action_steps=1)


@pytest.mark.parametrize(
    "kw, culprit",
    [
        ({"sampler": "euler", "video_steps": 0}, "video_steps"),
        ({"sampler": "euler", "action_steps": 2.5}, "action_steps"),
        ({"video_shift": math.nan}, "video_shift"),
        ({"sigma_data": 0.0}, "sigma_data"),
    ],
)
def test_model_sampler_settings(kw, culprit):
    with pytest.raises((ValueError, TypeError), match=culprit):
        WorldActionModel(CFG, **kw)


def test_model_keys_must_be_wamkeys():
    with pytest.raises(TypeError, match="keys"):
        WorldActionModel(CFG, keys={"proprio": "p"})


@pytest.mark.parametrize(
    "replace, err, culprit",
    [
        ({"history__mask": torch.ones(3, 2)}, TypeError, "mask"),
        ({"history__mask": torch.ones(3, 5, dtype=torch.bool)}, ValueError, "mask"),
        ({"history__latents": torch.zeros(3, 2, 2, 4, 4, dtype=torch.int64)}, TypeError, "latents"),
        ({"history__latents": torch.randn(3, 2, 4, 4, 2)}, ValueError, "latents"),
        ({"history__actions": torch.zeros(3, 2, 5, 3)}, ValueError, "actions"),
        ({"proprio": torch.zeros(3, 1, 4)}, ValueError, "proprio"),
        ({"proprio": torch.full((3, 4), math.nan)}, ValueError, "proprio"),
        ({"noise__action": torch.full((3, 2, 3), math.inf)}, ValueError, "action"),
    ],
)
def test_model_inputs_checked_by_key(replace, err, culprit):
    with pytest.raises(err, match=culprit):
        _model()(_td(**replace))


def test_model_empty_batch_is_refused_naming_it():
    with pytest.raises(ValueError, match="batch"):
        _model()(_td(0))


def test_policy_flags_and_generator():
    with pytest.raises(TypeError, match="fresh_noise"):
        WAMPolicy(_model(), fresh_noise="no")
    with pytest.raises(TypeError, match="generator"):
        WAMPolicy(_model(), generator=123)


def test_flow_loss_settings_and_targets():
    m = _model("euler")
    with pytest.raises(TypeError, match="plan_mix"):
        WAMFlowMatchingLoss(m, plan_mix="half")
    with pytest.raises(ValueError, match="video_shift"):
        WAMFlowMatchingLoss(m, video_shift=-1.0)
    with pytest.raises(ValueError, match="reduction"):
        WAMFlowMatchingLoss(m, reduction="average")
    td = _td()
    td["target", "video_plan"] = torch.randn(3, 1, 2, 4, 4)
    td["target", "action_chunk"] = torch.full((3, 2, 3), math.nan)
    with pytest.raises(ValueError, match="action_chunk"):
        WAMFlowMatchingLoss(m)(td)


def test_opd_loss_all_zero_and_int_labels():
    with pytest.raises(ValueError, match="flow_coeff"):
        OPDLoss(_model(), video_coeff=0.0, action_coeff=0.0, flow_coeff=0.0)
    td = _td()
    td["noise", "video"], td["noise", "action"] = torch.randn(3, 1, 2, 4, 4), torch.randn(3, 2, 3)
    td["teacher", "video_plan"] = torch.randn(3, 1, 2, 4, 4)
    td["teacher", "action_chunk"] = torch.zeros(3, 2, 3, dtype=torch.int32)
    with pytest.raises(TypeError, match="action_chunk"):
        OPDLoss(_model())(td)


def test_encode_frames_names_key_and_batch_size():
    codec = FrameAutoencoder(CodecConfig(image_size=16, latent_channels=2, latent_size=4, hidden=4))
    with pytest.raises(ValueError, match="batch_size"):
        EncodeFrames(codec, batch_size=0)
    with pytest.raises(ValueError, match="pixels"):
        EncodeFrames(codec)(
            TensorDict({"pixels": torch.zeros(2, 3, 16, 16, dtype=torch.uint8)}, [2])
        )
    with pytest.raises(ValueError, match="frames"):
        codec.encode(torch.full((2, 3, 16, 16), math.nan))


def test_history_transform_settings():
    with pytest.raises(ValueError, match="history"):
        WAMHistory(history=0, chunk=2, action_dim=3, latent_shape=(2, 4, 4))
    with pytest.raises(ValueError, match="latent_shape"):
        WAMHistory(history=2, chunk=2, action_dim=3, latent_shape=(2, 4))


def test_noise_bank_names_and_keys():
    with pytest.raises(TypeError, match="task"):
        LockedNoiseBank("   ", 0)
    with pytest.raises(ValueError, match="bank_id"):
        LockedNoiseBank("PushCube-v1", "0")
    with pytest.raises(ValueError, match="key"):
        LockedNoiseBank("PushCube-v1", 0).batch(seeds=[1], chunk_index=0, shapes={(): (2,)})


def test_screening_seeds_beyond_the_split():
    with pytest.raises(ValueError, match="screening scenes"):
        screening_seeds(200_000)


def test_paired_spec_seeds_and_banks():
    with pytest.raises(ValueError, match=r"seeds\[0\]"):
        PairedSpec(lambda: None, seeds=[-1], noise_banks=[0], task="PushCube-v1")
    with pytest.raises(TypeError, match="noise_banks"):
        PairedSpec(lambda: None, seeds=[1_000_000], noise_banks=[0.5], task="PushCube-v1")


def test_binomial_cdf_p():
    with pytest.raises(ValueError, match="p must be"):
        binomial_cdf(1, 3, p=1.5)


def test_save_checkpoint_over_a_file(tmp_path):
    f = tmp_path / "notadir"
    f.write_text("x")
    with pytest.raises(FileExistsError, match="notadir"):
        _model().save_pretrained(f)
    assert f.read_text() == "x"


def test_release_card_negative_temperature(tmp_path):
    from torchrl_wamopd.releases import Release, released_dir

    d = tmp_path / "rel"
    shutil.copytree(released_dir("PushCube-v1"), d)
    card = json.loads((d / "card.json").read_text())
    card.setdefault("deployment", {})["student_noise_scale"] = -1.0
    (d / "card.json").write_text(json.dumps(card))
    with pytest.raises(ValueError, match="student_noise_scale"):
        Release.load(d).noise_scale("student")


def test_check_tensor_by_layout_not_size():
    with pytest.raises(ValueError, match=r"x must have shape \[\*, 3\]"):
        check_tensor(torch.zeros(3, 2), "x", shape=(None, 3))


# -- round 2 ------------------------------------------------------------------------------
def _labeler():
    from torchrl_wamopd.transforms import TeacherLabeler

    return TeacherLabeler(_model("euler"), noise_bank=LockedNoiseBank("PushCube-v1", 0))


def _context(**replace):
    td = _td(2)
    td["scene_seed"] = torch.tensor([900_000, 900_001])
    td["macro_step"] = torch.zeros(2, dtype=torch.int64)
    td.update({tuple(k.split("__")) if "__" in k else k: v for k, v in replace.items()})
    return td


@pytest.mark.parametrize(
    "replace, culprit",
    [
        ({"scene_seed": torch.tensor([900_000.5, 900_001.5], dtype=torch.float64)}, "scene_seed"),
        ({"macro_step": torch.tensor([0.5, 1.5])}, "macro_step"),
    ],
)
def test_labeler_refuses_float_noise_keys(replace, culprit):
    with pytest.raises(TypeError, match=rf"'{culprit}' \(noise key\) must be an int tensor"):
        _labeler()(_context(**replace))
    _labeler()(_context())  # int keys label


def test_cli_out_naming_a_file(tmp_path):
    from torchrl_wamopd.cli import main

    f = tmp_path / "afile.txt"
    f.write_text("x")
    with pytest.raises(FileExistsError, match=r"--out .*afile\.txt is a file"):
        main(["eval", "--seeds", "1", "--out", str(f)])
    assert f.read_text() == "x"


def test_cli_config_of_an_unknown_schema(tmp_path):
    from torchrl_wamopd.cli import main

    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({"schema": 99}))
    with pytest.raises(ValueError, match=r"cfg\.json: OPDConfig schema 99 .* \(1, 2\)"):
        main(["opd", "--config", str(cfg), "--out", str(tmp_path / "o"), "--print-config"])
    cfg.write_text(json.dumps({"schema": 2}))
    assert main(["opd", "--config", str(cfg), "--out", str(tmp_path / "o"), "--print-config"]) == 0


def test_cli_ppo_frames_below_one_batch(tmp_path):
    from torchrl_wamopd.cli import main

    argv = ["ppo", "--frames", "10", "--frames-per-batch", "100", "--out", str(tmp_path / "o"),
            "--print-config"]  # fmt: skip
    with pytest.raises(ValueError, match=r"total_frames \(--frames\)=10 must be >= frames_per"):
        main(argv)


def test_release_config_image_size_the_codec_cannot_take():
    from torchrl_wamopd.trainers import ReleaseConfig

    with pytest.raises(ValueError, match=r"ReleaseConfig\.image_size=50 .*codec\.latent_size=8"):
        ReleaseConfig.from_dict({"image_size": 50})
    assert ReleaseConfig(image_size=32).codec_config().image_size == 32


def test_ppo_config_control_mode():
    from torchrl_wamopd.baselines import PPOConfig

    with pytest.raises(ValueError, match=r"PPOConfig\.control_mode must be one of .*pd_teleport"):
        PPOConfig(control_mode="pd_teleport")
    assert PPOConfig(control_mode="pd_ee_delta_pose").control_mode == "pd_ee_delta_pose"


@pytest.mark.parametrize(
    "kw, err, culprit",
    [
        (
            {"methods": ("opd_fixed",) * 2},
            ValueError,
            r"CompareConfig\.methods must name each method once",
        ),
        ({"methods": "ppo_scratch"}, TypeError, r"CompareConfig\.methods must be a list"),
        ({"banks": "01"}, TypeError, r"CompareConfig\.banks must be a list"),
        ({"banks": (0, 0)}, ValueError, r"CompareConfig\.banks must be distinct"),
        ({"banks": (0.5,)}, TypeError, r"CompareConfig\.banks\[0\]"),
        ({"num_seeds": 0}, ValueError, r"CompareConfig\.num_seeds"),
        ({"eval_workers": 1.5}, TypeError, r"CompareConfig\.eval_workers"),
    ],
)
def test_compare_config_methods_and_banks(kw, err, culprit):
    from torchrl_wamopd.compare import CompareConfig

    with pytest.raises(err, match=culprit):
        CompareConfig(**kw)


def test_compare_config_unknown_schema_in_a_file(tmp_path):
    from torchrl_wamopd.compare import CompareConfig
    from torchrl_wamopd.utils.cliargs import read_config_file

    cfg = tmp_path / "c.json"
    cfg.write_text(json.dumps({"schema": "torchrl_wamopd.compare_config/v9"}))
    with pytest.raises(ValueError, match=r"c\.json: CompareConfig schema .*v9"):
        read_config_file(cfg, CompareConfig)


@pytest.mark.parametrize(
    "kw, culprit",
    [
        ({"action_disagreement": math.nan}, "action_disagreement must be a finite"),
        ({"action_disagreement": -0.1}, "action_disagreement must be >= 0"),
        ({"action_disagreement": 0.1, "plan_disagreement": math.inf}, "plan_disagreement"),
        ({"action_disagreement": 0.1, "screening_successes": 30, "screening_scenes": 10,
          "screening_banks": 2}, "screening_successes=30 is more than the screening units"),
        ({"action_disagreement": 0.1, "screening_successes": 30, "screening_scenes": 10},
         "screening_successes=30"),
        ({"action_disagreement": 0.1, "screening_scenes": -1}, "screening_scenes"),
    ],
)  # fmt: skip
def test_selection_candidate_metrics(kw, culprit):
    from torchrl_wamopd.evaluation import Candidate

    with pytest.raises(ValueError, match=culprit):
        Candidate(name="step_0", **kw)


def test_choose_noise_scale_nan_or_bad_counts():
    from torchrl_wamopd.evaluation import choose_noise_scale

    with pytest.raises(ValueError, match="noise scale .* finite"):
        choose_noise_scale({math.nan: 3, 1.0: 2})
    with pytest.raises(TypeError, match=r"successes\[1\.0\]"):
        choose_noise_scale({1.0: 2.5})
    with pytest.raises(TypeError, match="successes must map"):
        choose_noise_scale([(1.0, 2)])


def test_make_env_fn_unknown_task_at_construction():
    from torchrl_wamopd.envs import make_env_fn

    with pytest.raises(KeyError, match=r"'NoSuchTask-v9'.*PushCube-v1"):
        make_env_fn("NoSuchTask-v9")
    with pytest.raises(TypeError, match="task"):
        make_env_fn(None)


def test_make_collector_counts():
    from torchrl_wamopd.envs import make_collector, make_env_fn

    env_fn = make_env_fn("PushCube-v1")
    with pytest.raises(ValueError, match="frames_per_batch must be >= 1, got 0"):
        make_collector(env_fn, None, frames_per_batch=0, total_frames=10)
    with pytest.raises(ValueError, match="total_frames must be -1"):
        make_collector(env_fn, None, frames_per_batch=2, total_frames=0)
    with pytest.raises(ValueError, match="seed"):
        make_collector(env_fn, None, frames_per_batch=2, seed=-1)


def test_unknown_sim_backend_before_gym_make():
    from torchrl_wamopd.envs.build import resolve_backends

    with pytest.raises(ValueError, match="unknown sim_backend 'tpu'"):
        resolve_backends("state", 1, "tpu", "auto")
    assert resolve_backends("state", 1, "cpu", "auto")[0] == "cpu"


def test_env_step_without_batch_dim_and_zero_rollout():
    from torchrl_wamopd.envs import ManiSkillEnv

    env = ManiSkillEnv("PushCube-v1", obs_mode="state", action_chunk=2, seed=0)
    try:
        td = env.reset(seed=1)
        td.set("action", torch.zeros(1, 2, 8))
        with pytest.raises(ValueError, match=r"'action' must be \(1, 2, 8\) .*got \(2, 8\)"):
            env.step(td[0])
        with pytest.raises(ValueError, match="rollout max_steps must be >= 1"):
            env.rollout(0)
        assert env.rollout(1).batch_size == torch.Size([1, 1])
    finally:
        env.close()


def test_paired_spec_fork():
    with pytest.raises(ValueError, match=r"start_method='fork' hangs"):
        PairedSpec(lambda: None, seeds=[1_000_000], noise_banks=[0], backend="process",
                   num_workers=2, start_method="fork")  # fmt: skip
    with pytest.raises(ValueError, match=r"PairedSpec\.start_method must be one of"):
        PairedSpec(lambda: None, seeds=[1_000_000], noise_banks=[0], start_method="threads")


def test_paired_evaluate_unknown_policy_ids():
    from torchrl_wamopd.evaluation import paired_evaluate

    spec = PairedSpec(lambda: None, seeds=[1_000_000], noise_banks=[0], task="PushCube-v1")
    with pytest.raises(KeyError, match=r"policy_ids names \['ghost'\]"):
        paired_evaluate({"a": _model()}, spec, policy_ids={"ghost": "x"})
    with pytest.raises(TypeError, match="policy_ids must map"):
        paired_evaluate({"a": _model()}, spec, policy_ids=["a"])


def test_outcome_cache_env_key(tmp_path):
    from torchrl_wamopd.evaluation.cache import OutcomeCache

    for bad in (None, "", 3):
        with pytest.raises(TypeError, match="env_key"):
            OutcomeCache(tmp_path, env_key=bad)


@pytest.mark.parametrize("target", [1.5, -0.1, math.nan])
def test_steps_to_reach_target_is_a_rate(target):
    from torchrl_wamopd.compare import steps_to_reach

    with pytest.raises(ValueError, match="steps_to_reach target"):
        steps_to_reach([{"env_steps": 100, "success_rate": 0.5}], target)


def test_release_with_teacher_and_student_swapped(tmp_path):
    from torchrl_wamopd.releases import Release, released_dir

    d = tmp_path / "rel"
    shutil.copytree(released_dir("PushCube-v1"), d)
    shutil.rmtree(d / "student")
    shutil.copytree(d / "teacher", d / "student")
    with pytest.raises(ValueError, match=r"student_sampler records a 'consistency' sampler.*euler"):
        Release.load(d)


def test_to_uint8_frames_rank_and_write_report_type(tmp_path):
    from torchrl_wamopd.evaluation import to_uint8_frames, write_report

    with pytest.raises(ValueError, match=r"frames must be .* got shape \(5,\)"):
        to_uint8_frames(torch.zeros(5))
    with pytest.raises(TypeError, match="write_report takes a PairedResult as result"):
        write_report({"units": []}, tmp_path)
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize(
    "data, err, culprit",
    [
        ({"policies": ["a"]}, ValueError, "expected schema"),
        ({"schema": "torchrl_wamopd.paired_evaluation/v1", "config": {}}, KeyError, "units"),
        ({"schema": "torchrl_wamopd.paired_evaluation/v1", "config": {"policies": "a"},
          "units": []}, TypeError, "policies"),
        ({"schema": "torchrl_wamopd.paired_evaluation/v1", "config": {},
          "units": [{"seed": 1}]}, KeyError, "task"),
    ],
)  # fmt: skip
def test_paired_result_from_json_names_the_file(tmp_path, data, err, culprit):
    from torchrl_wamopd.evaluation import PairedResult

    f = tmp_path / "paired.json"
    f.write_text(json.dumps(data))
    with pytest.raises(err, match=rf"result file .*paired\.json.*{culprit}"):
        PairedResult.from_json(f)
    f.write_text("[1, 2")
    with pytest.raises(ValueError, match=r"paired\.json is not valid JSON"):
        PairedResult.from_json(f)


@pytest.mark.parametrize("key", ["history__latents", "proprio", "history__actions"])
def test_model_float64_input_names_key_and_dtype(key):
    b = _td()
    replace = {key: b[tuple(key.split("__")) if "__" in key else key].double()}
    name = key.split("__")[-1]
    with pytest.raises(TypeError, match=rf"{name}.*must be torch\.float32 .*got torch\.float64"):
        _model()(_td(**replace))
    with pytest.raises(TypeError, match=r"noise for .*float64"):
        _model()(_td(noise__action=torch.randn(3, 2, 3, dtype=torch.float64)))
    _model()(_td(task_cond=torch.zeros(3, 3, dtype=torch.float64)))  # task_cond is cast

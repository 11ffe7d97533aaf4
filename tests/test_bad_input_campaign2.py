"""Regression tests of the fixes made after the independent campaign (issue 44, second pass).

Each test feeds one bad input found by ``experiments/hardening_campaign2`` and asserts the
error's type and that its message names the culprit. All run without the simulator.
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

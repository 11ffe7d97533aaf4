"""Replay buffers and the labelling transform; locked noise banks and seeds."""

from __future__ import annotations

import math

import torch
from _harness import case, labelled_td, tiny_model, tiny_td


def labeler(**kw):
    from torchrl_wamopd.modules import LockedNoiseBank
    from torchrl_wamopd.transforms import TeacherLabeler

    kw.setdefault("noise_bank", LockedNoiseBank("PushCube-v1", 0))
    return TeacherLabeler(tiny_model("euler"), **kw)


def context(batch=2, **replace):
    """What a collector writes: history + scene seed + macro step + the student's output."""
    td = tiny_td(batch)
    td["scene_seed"] = torch.arange(batch, dtype=torch.int64) + 900_000
    td["macro_step"] = torch.zeros(batch, dtype=torch.int64)
    out = tiny_model()(td.clone())
    td["video_plan"] = out["video_plan"]
    td["noise", "video"], td["noise", "action"] = out["noise", "video"], out["noise", "action"]
    for k, v in replace.items():
        key = tuple(k.split("__")) if "__" in k else k
        if v is None:
            del td[key]
        else:
            td[key] = v
    return td


# -- TeacherLabeler -----------------------------------------------------------------------------
@case("buffers", "mode")
def labeler_bad_mode():
    labeler(mode="greedy")


@case("buffers", "noise")
def labeler_bad_noise():
    labeler(noise="correlated")


@case("buffers", "batch_size")
def labeler_zero_batch():
    labeler(batch_size=0)


@case("buffers", "video_steps")
def labeler_zero_video_steps():
    labeler(video_steps=0)


@case("buffers", "noise_scale")
def labeler_nan_noise_scale():
    labeler(noise_scale=math.nan)


@case("buffers", "noise_bank")
def labeler_bank_wrong_type():
    labeler(noise_bank=0)


@case("buffers", "scene_seed")
def labeler_scene_seed_float():
    """A float scene seed (0.5) would be truncated into another context's noise key."""
    labeler()(context(scene_seed=torch.tensor([900_000.5, 900_001.5], dtype=torch.float64)))


@case("buffers", "macro_step")
def labeler_macro_step_float():
    labeler()(context(macro_step=torch.tensor([0.5, 1.5])))


@case("buffers", "history", "latents")
def labeler_latents_wrong_shape():
    labeler()(context(history__latents=torch.randn(2, 2, 3, 4, 4)))


# -- replay buffer with the labeller ------------------------------------------------------------


@case("buffers", "noise", "video")
def buffer_extend_nan_noise():
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(8), batch_size=2)
    rb.append_transform(labeler(noise="shared"), invert=True)
    rb.extend(context(noise__video=torch.full((2, 1, 2, 4, 4), float("nan"))))


@case("buffers", "history", "latents")
def opd_loss_on_sample_with_wrong_history_len():
    """Contexts built with K = 3 fed to a K = 2 student."""
    from torchrl_wamopd.objectives import OPDLoss

    td = labelled_td(history__latents=torch.randn(3, 3, 2, 4, 4))
    OPDLoss(tiny_model())(td)


# -- locked noise banks -------------------------------------------------------------------------
def bank(i=0, task="PushCube-v1"):
    from torchrl_wamopd.modules import LockedNoiseBank

    return LockedNoiseBank(task, i)


@case("noise", "shape")
def bank_negative_shape():
    bank().noise(seed=1, role="video", chunk_index=0, shape=(2, -1))


@case("noise", "shape")
def bank_shape_float():
    bank().noise(seed=1, role="video", chunk_index=0, shape=(2.5, 3))


@case("noise", "chunk_index")
def bank_chunk_index_below_minus_one():
    bank().noise(seed=1, role="video", chunk_index=-2, shape=(2,))


@case("noise", "seed")
def bank_seed_numpy_float():
    import numpy as np

    bank().noise(seed=np.float64(3.0), role="video", chunk_index=0, shape=(2,))


@case("noise", "device")
def bank_bad_device():
    bank().noise(seed=1, role="video", chunk_index=0, shape=(2,), device="tpu:0")


@case("noise", "seeds", "seed")
def bank_batch_seed_negative():
    bank().batch(seeds=[1, -3], chunk_index=0, shapes={("noise", "video"): (2,)})


@case("noise", "shapes", "key")
def bank_batch_empty_key():
    bank().batch(seeds=[1], chunk_index=0, shapes={(): (2,)})


@case("noise", "bank_id")
def bank_id_negative_string_digits():
    """bank '0' (a name) and bank 0 (an id) must not silently give the same noise."""
    a = bank(0).noise(seed=1, role="video", chunk_index=0, shape=(4,))
    b = bank("0").noise(seed=1, role="video", chunk_index=0, shape=(4,))
    return None if torch.equal(a, b) else "clear"


@case("noise", "role")
def bank_role_collision_with_separator():
    """Adversarial names: ('a|b', 'c') and ('a', 'b|c') must give different noise."""
    from torchrl_wamopd.modules import LockedNoiseBank

    a = LockedNoiseBank("T|1", 0).key_seed(seed=0, role="video", chunk_index=0, shape=(2,))
    b = LockedNoiseBank("T", "1|0").key_seed(seed=0, role="video", chunk_index=0, shape=(2,))
    return None if a == b else "clear"


@case("noise", "task")
def bank_task_whitespace():
    bank(0, task="   ")


@case("noise", "seed")
def check_seeds_generator_input():
    """A generator of seeds is accepted once and the split check still applies."""
    from torchrl_wamopd.utils import SCREENING_SEEDS, check_seeds

    check_seeds((s for s in [899_999]), "screening_seeds", split=SCREENING_SEEDS)


@case("noise", "screening scenes")
def screening_seeds_too_many():
    from torchrl_wamopd.utils import screening_seeds

    screening_seeds(200_000)


@case("noise", "noise_scale")
def policy_negative_noise_scale_from_release():
    from _harness import release

    release().policy("student", noise_scale=-0.1)

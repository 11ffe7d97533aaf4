"""TensorDicts into the public modules and losses: keys, dtypes, layouts, batches, values."""

from __future__ import annotations

import torch
from _harness import case, labelled_td, tiny_cfg, tiny_model, tiny_td
from tensordict import TensorDict


def policy():
    from torchrl_wamopd.modules import WAMPolicy

    return WAMPolicy(tiny_model())


def opd_loss(**kw):
    from torchrl_wamopd.objectives import OPDLoss

    return OPDLoss(tiny_model(), **kw)


# -- the model and the policy --------------------------------------------------------------
@case("tensors", "history", "mask")
def model_mask_float():
    tiny_model()(tiny_td(history__mask=torch.ones(3, 2)))


@case("tensors", "history", "latents")
def model_latents_float64():
    tiny_model()(tiny_td(history__latents=torch.randn(3, 2, 2, 4, 4, dtype=torch.float64)))


@case("tensors", "history", "latents")
def model_latents_integer():
    tiny_model()(tiny_td(history__latents=torch.zeros(3, 2, 2, 4, 4, dtype=torch.int64)))


@case("tensors", "proprio")
def model_proprio_extra_dim():
    tiny_model()(tiny_td(proprio=torch.zeros(3, 1, 4)))


@case("tensors", "task_cond")
def model_task_cond_missing():
    tiny_model()(tiny_td(task_cond=None))


@case("tensors", "history", "latents")
def model_latents_channels_last_size():
    """Right element count, wrong layout: [B, K, h, w, C] instead of [B, K, C, h, w]."""
    tiny_model()(tiny_td(history__latents=torch.randn(3, 2, 4, 4, 2)))


@case("tensors", "history", "actions")
def model_actions_chunk_mismatch():
    tiny_model()(tiny_td(history__actions=torch.zeros(3, 2, 5, 3)))


@case("tensors", "batch", "empty")
def model_empty_batch():
    """An empty batch gives an empty result (TensorDict convention) or a named refusal."""
    out = tiny_model()(tiny_td(0))
    return "clear" if out["action_chunk"].shape[0] == 0 else None


@case("tensors", "noise")
def model_act_noise_of_other_batch():
    """act() with caller noise of batch 2 for a td of batch 3."""
    td = tiny_td(3)
    td["video_plan"] = torch.randn(3, 1, 2, 4, 4)
    tiny_model().act(td, noise=torch.randn(2, 2, 3))


@case("tensors", "noise", "video")
def model_supplied_noise_wrong_shape():
    td = tiny_td(noise__video=torch.randn(3, 1, 2, 2, 2))
    tiny_model()(td)


@case("tensors", "noise", "action")
def model_supplied_noise_inf():
    td = tiny_td(noise__action=torch.full((3, 2, 3), float("inf")))
    tiny_model()(td)


@case("tensors", "history", "mask")
def model_mask_wrong_length():
    tiny_model()(tiny_td(history__mask=torch.ones(3, 5, dtype=torch.bool)))


@case("tensors", "proprio")
def model_input_on_meta_device():
    td = tiny_td()
    td["proprio"] = torch.zeros(3, 4, device="meta")
    tiny_model()(td)


@case("tensors", "proprio")
def policy_forward_nan_proprio():
    """NaN in a policy input is refused (not turned into NaN actions)."""
    policy()(tiny_td(proprio=torch.full((3, 4), float("nan"))))


@case("tensors", "proprio")
def policy_missing_proprio():
    policy()(tiny_td(proprio=None))


@case("tensors", "mean", "std", "action_std")
def model_set_normalization_zero_std():
    tiny_model().set_normalization(action_mean=torch.zeros(3), action_std=torch.zeros(3))


@case("tensors", "action_mean", "shape", "mean")
def model_set_normalization_wrong_size():
    tiny_model().set_normalization(action_mean=torch.zeros(5), action_std=torch.ones(5))


# -- losses -------------------------------------------------------------------------------
@case("tensors", "teacher", "video_plan")
def opd_loss_missing_label():
    opd_loss()(labelled_td(teacher__video_plan=None))


@case("tensors", "teacher", "action_chunk")
def opd_loss_label_int_dtype():
    opd_loss()(labelled_td(teacher__action_chunk=torch.zeros(3, 2, 3, dtype=torch.int32)))


@case("tensors", "action_mask")
def opd_loss_action_mask_wrong_length():
    opd_loss()(labelled_td(action_mask=torch.ones(3, 5, dtype=torch.bool)))


@case("tensors", "collector", "mask")
def opd_loss_collector_mask_all_false():
    """A batch whose every row is masked out: the loss would divide by zero."""
    loss = opd_loss()(labelled_td(collector__mask=torch.zeros(3, dtype=torch.bool)))
    total = sum(v for k, v in loss.items() if k.startswith("loss_"))
    return None if not torch.isfinite(total) else "clear"


@case("tensors", "noise", "flow")
def opd_loss_flow_noise_wrong_shape():
    opd_loss()(labelled_td(noise__flow=torch.randn(3, 7)))


@case("tensors", "teacher", "video_plan")
def opd_loss_nan_video_label():
    opd_loss()(labelled_td(teacher__video_plan=torch.full((3, 1, 2, 4, 4), float("nan"))))


@case("tensors", "target", "action_chunk")
def flow_loss_nan_target():
    from torchrl_wamopd.objectives import WAMFlowMatchingLoss

    loss = WAMFlowMatchingLoss(tiny_model("euler"))
    loss(labelled_td(target__action_chunk=torch.full((3, 2, 3), float("nan"))))


@case("tensors", "target", "video_plan")
def flow_loss_missing_target():
    from torchrl_wamopd.objectives import WAMFlowMatchingLoss

    WAMFlowMatchingLoss(tiny_model("euler"))(labelled_td(target__video_plan=None))


@case("tensors", "batch", "empty")
def flow_loss_empty_batch():
    from torchrl_wamopd.objectives import WAMFlowMatchingLoss

    out = WAMFlowMatchingLoss(tiny_model("euler"))(labelled_td(0))
    return None if any(not torch.isfinite(v).all() for v in out.values()) else "clear"


@case("tensors", "loss_vid")
def gradient_interaction_missing_key():
    from torchrl_wamopd.objectives import gradient_interaction

    loss = opd_loss()(labelled_td())
    gradient_interaction(loss, tiny_model().network.parameters(), video_key="loss_vid")


# -- transforms ----------------------------------------------------------------------------
@case("tensors", "pixels")
def encode_frames_float_pixels():
    """float pixels in [0, 1] where uint8 [0, 255] are expected."""
    from _harness import tiny_codec

    from torchrl_wamopd.transforms import EncodeFrames

    t = EncodeFrames(tiny_codec())
    t(TensorDict({"pixels": torch.rand(2, 16, 16, 3)}, [2]))


@case("tensors", "pixels")
def encode_frames_wrong_image_size():
    from _harness import tiny_codec

    from torchrl_wamopd.transforms import EncodeFrames

    t = EncodeFrames(tiny_codec())
    t(TensorDict({"pixels": torch.zeros(2, 32, 32, 3, dtype=torch.uint8)}, [2]))


@case("tensors", "pixels")
def encode_frames_channels_first():
    from _harness import tiny_codec

    from torchrl_wamopd.transforms import EncodeFrames

    t = EncodeFrames(tiny_codec())
    t(TensorDict({"pixels": torch.zeros(2, 3, 16, 16, dtype=torch.uint8)}, [2]))


@case("tensors", "frames")
def codec_encode_nan_frames():
    from _harness import tiny_codec

    tiny_codec().encode(torch.full((2, 3, 16, 16), float("nan")))


@case("tensors", "latent")
def codec_decode_wrong_channels():
    from _harness import tiny_codec

    tiny_codec().decode(torch.zeros(2, 5, 4, 4))


@case("tensors", "history")
def history_transform_zero_history():
    from torchrl_wamopd.transforms import WAMHistory

    WAMHistory(history=0, chunk=2, action_dim=3, latent_shape=(2, 4, 4))


@case("tensors", "latent_shape")
def history_transform_bad_latent_shape():
    from torchrl_wamopd.transforms import WAMHistory

    WAMHistory(history=2, chunk=2, action_dim=3, latent_shape=(2, 4))


@case("tensors", "batch_size")
def encode_frames_zero_batch_size():
    from _harness import tiny_codec

    from torchrl_wamopd.transforms import EncodeFrames

    EncodeFrames(tiny_codec(), batch_size=0)


@case("tensors", "history")
def build_contexts_missing_episode_key():
    from torchrl_wamopd.transforms import build_history_contexts

    c = tiny_cfg()
    data = TensorDict({"latent": torch.randn(4, 2, 4, 4), "action": torch.zeros(4, 2, 3),
                       "macro_step": torch.arange(4)}, [4])  # fmt: skip
    build_history_contexts(data, history=c.history)


@case("tensors", "history")
def build_contexts_zero_history():
    from torchrl_wamopd.transforms import build_history_contexts

    data = TensorDict({"latent": torch.randn(4, 2, 4, 4), "action": torch.zeros(4, 2, 3),
                       "macro_step": torch.arange(4), "episode": torch.zeros(4, dtype=torch.long)},
                      [4])  # fmt: skip
    build_history_contexts(data, history=0)

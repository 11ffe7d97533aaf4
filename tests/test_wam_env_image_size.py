"""make_wam_env renders at the codec's resolution unless told otherwise (real simulator)."""

import pytest

from torchrl_wamopd.models import CodecConfig, FrameAutoencoder, WAMConfig
from torchrl_wamopd.transforms import make_wam_env

CFG = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=4, action_dim=8,
                latent_channels=8, latent_size=4, proprio_dim=18)  # fmt: skip


def test_a_32px_codec_gets_32px_frames_without_naming_the_size():
    codec = FrameAutoencoder(CodecConfig(image_size=32, latent_size=4))
    env = make_wam_env("PushCube-v1", codec=codec, config=CFG, max_macro_steps=2)
    try:
        td = env.reset(seed=0)
        assert td["pixels"].shape[-3:] == (32, 32, 3)
        assert td["history", "latents"].shape[-3:] == (8, 4, 4)
    finally:
        env.close()


def test_a_size_other_than_the_codecs_is_refused_naming_both():
    codec = FrameAutoencoder(CodecConfig(image_size=32, latent_size=4))
    with pytest.raises(ValueError, match=r"codec was built for 32px frames, env renders 64px"):
        make_wam_env("PushCube-v1", codec=codec, config=CFG, image_size=64)

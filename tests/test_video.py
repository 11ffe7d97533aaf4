"""Roll-out videos: real frames beside the decoded plan, one mp4 per (unit, policy)."""

import json

import numpy as np
import pytest
import torch

from torchrl_wamopd.evaluation import PairedSpec, paired_evaluate
from torchrl_wamopd.evaluation.video import EpisodeVideoRecorder, read_mp4, write_mp4
from torchrl_wamopd.models import FrameAutoencoder, WAMConfig
from torchrl_wamopd.modules import WAMPolicy, WorldActionModel
from torchrl_wamopd.transforms import make_wam_env

CFG = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=4, action_dim=8,
                latent_channels=8, latent_size=8, proprio_dim=18, patch_size=4)  # fmt: skip
STEPS = 3


def test_write_mp4_round_trip_and_bad_frames(tmp_path):
    frames = np.zeros((4, 15, 33, 3), np.uint8)  # odd sizes: padded to even
    frames[:, :, :16] = 200
    back = read_mp4(write_mp4(tmp_path / "a.mp4", frames, fps=4))
    assert back.shape == (4, 16, 34, 3)
    assert np.abs(back[:, :15, :33].astype(int) - frames).mean() < 4  # lossy, but close
    assert not list(tmp_path.glob(".*"))  # no temporary file left behind
    with pytest.raises(ValueError, match=r"uint8 frames \[T, H, W, 3\].*float32.*b.mp4"):
        write_mp4(tmp_path / "b.mp4", np.zeros((2, 8, 8, 3), np.float32))
    with pytest.raises(ValueError, match="max_units"):
        EpisodeVideoRecorder(max_units=0)


@pytest.mark.slow
def test_videos_of_a_tiny_real_evaluation(tmp_path):
    from torchrl.record import CSVLogger

    torch.manual_seed(0)
    codec = FrameAutoencoder(hidden=4).freeze()
    policies = {
        "teacher": WAMPolicy(WorldActionModel(CFG, sampler="euler", video_steps=2, action_steps=2)),
        "released": WAMPolicy(WorldActionModel(CFG, sampler="consistency")),
    }

    def env_fn():
        return make_wam_env("PushCube-v1", codec=codec, config=CFG, max_macro_steps=STEPS)

    def decode(z):
        return codec.decode(z.reshape(-1, *codec.config.latent_shape))

    rec = EpisodeVideoRecorder(decode, max_units=2)
    reals = {}

    def on_step(**kw):
        rec(**kw)
        key = (kw["seed"], kw["bank"], kw["policy"])
        reals.setdefault(key, []).append(kw["td"].get(("next", "pixels"))[0].numpy())

    with torch.no_grad():
        spec = PairedSpec(env_fn, task="PushCube-v1", seeds=[7, 8], noise_banks=[0],
                          max_macro_steps=STEPS, progress_bar=False, bootstrap_resamples=1)  # fmt: skip
        res = paired_evaluate(policies, spec, on_step=on_step)
    paths = rec.save(tmp_path / "videos", fps=5)
    names = sorted(p.name for p in paths)
    assert names == sorted(f"PushCube-v1_seed{s}_bank0_{p}.mp4" for s in (7, 8) for p in policies)
    for u in res.units:
        for p, o in u["outcomes"].items():
            video = read_mp4(tmp_path / "videos" / f"PushCube-v1_seed{u['seed']}_bank0_{p}.mp4")
            # one frame per macro-step; [real 64 x 64 | decoded plan 64 x 64]
            assert video.shape == (o["macro_steps"], 64, 128, 3)
            real = np.stack(reals[(u["seed"], 0, p)])
            assert np.abs(video[:, :, :64].astype(int) - real).mean() < 6  # the real frames
            clip = rec.clips[("PushCube-v1", u["seed"], 0, p)]
            assert np.abs(video.astype(int) - clip).mean() < 6
            assert not np.array_equal(clip[..., :64, :], clip[..., 64:, :])  # a plan panel
    # TorchRL's logger machinery takes the same clips ([1, T, 3, H, W])
    logger = CSVLogger("eval", log_dir=str(tmp_path / "logs"), video_format="pt")
    assert rec.save(tmp_path / "unused", logger=logger) == []
    logged = sorted((tmp_path / "logs" / "eval" / "videos").glob("*.pt"))
    assert len(logged) == 4
    v = torch.load(logged[0])
    assert v.dtype == torch.uint8 and v.shape[0] == 1 and tuple(v.shape[2:]) == (3, 64, 128)


@pytest.mark.slow
def test_wamopd_eval_video_flag(tmp_path):
    from torchrl_wamopd.cli import main

    out = tmp_path / "eval"
    argv = ["eval", "--task", "PushCube-v1", "--seeds", "2", "--banks", "0", "1",
            "--max-macro-steps", "2", "--video", "1", "--out", str(out)]  # fmt: skip
    assert main(argv) == 0
    units = json.loads((out / "paired.json").read_text())["units"]
    videos = sorted((out / "videos").glob("*.mp4"))
    # the first unit only, one video per policy, as long as its episode
    assert [v.name for v in videos] == [
        f"PushCube-v1_seed1000000_bank0_{p}.mp4" for p in ("released", "teacher")
    ]
    for v in videos:
        policy = v.stem.rsplit("_", 1)[1]
        assert read_mp4(v).shape[0] == units[0]["outcomes"][policy]["macro_steps"]


def test_eval_video_flag_is_checked_and_is_run_control(tmp_path, capsys):
    from torchrl_wamopd.cli import main

    argv = ["eval", "--seeds", "2", "--out", str(tmp_path / "e"), "--print-config"]
    with pytest.raises(ValueError, match="--video must be >= 0, got -1"):
        main([*argv, "--video", "-1"])
    assert main([*argv, "--video", "2"]) == 0
    assert "video" not in json.loads(capsys.readouterr().out)  # like --workers: not config

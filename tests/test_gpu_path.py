"""The batched path: ``ManiSkillEnv(num_envs=B, sim_backend="physx_cuda", device="cuda")``.

Each test runs on two set-ups: one CPU env (``physx_cpu``, B = 1; ManiSkill 3.0.1's
CPU sim runs a single env per process, so a CPU batch cannot be built) and, marked
``gpu``, a batch of B = 4 GPU envs, skipped without CUDA. ``scripts/gpu_check.sh``
runs the ``gpu`` ones on a CUDA machine. The wrapper has one step path, so the CPU
run checks the same code the GPU run does, at B = 1.
"""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from torchrl_wamopd.envs import ManiSkillEnv

TASK = "PickCube-v1"
CUDA = torch.cuda.is_available()
_needs_cuda = pytest.mark.skipif(not CUDA, reason="GPU sim (physx_cuda) needs CUDA")

SETUPS = [
    pytest.param(("physx_cpu", 1, "cpu"), id="cpu-B1"),
    pytest.param(("physx_cuda", 4, "cuda"), id="cuda-B4", marks=[pytest.mark.gpu, _needs_cuda]),
]


def make(setup, **kwargs) -> ManiSkillEnv:
    sim_backend, num_envs, device = setup
    return ManiSkillEnv(TASK, num_envs=num_envs, sim_backend=sim_backend, device=device, **kwargs)


def test_several_cpu_envs_are_a_clear_error():
    with pytest.raises(ValueError, match="one env per process"):
        ManiSkillEnv(TASK, num_envs=2, sim_backend="physx_cpu")


@pytest.mark.parametrize("setup", SETUPS)
def test_batched_specs_seeds_devices(setup):
    env = make(setup, action_chunk=2)
    B, device = setup[1], torch.device(setup[2])
    assert env.batch_size == (B,) and env.device.type == device.type
    assert env.pairing_config()["num_envs"] == B
    assert env.pairing_config()["sim_backend"] == setup[0]
    check_env_specs(env, seed=0)
    td = env.reset(seed=100)
    assert td["scene_seed"].tolist() == list(range(100, 100 + B))  # env i gets seed + i
    td = env.rand_step(td)
    for key, value in td.items(True, True):
        assert value.device.type == device.type, key
        assert value.shape[0] == B, key
    assert td["action"].shape == (B, 2, env.action_dim)
    env.close()


@pytest.mark.parametrize("setup", SETUPS)
def test_done_sub_envs_are_reset_in_a_rollout(setup):
    """Short episodes in a roll-out: done envs get new scene seeds, the others keep theirs."""
    env = make(setup, action_chunk=2, max_episode_steps=3, seed=0)
    B = setup[1]
    td = env.reset(seed=10)
    if B > 1:  # half the batch restarts: the two halves end at different macro-steps
        td["_reset"] = (torch.arange(B, device=env.device) % 2 == 0).unsqueeze(-1)
        env.rand_step(td)
        td = env.reset(td.select("_reset"))
    rollout = env.rollout(4, break_when_any_done=False, tensordict=td)
    done = rollout["next", "done"].squeeze(-1)  # [B, T]
    seeds = rollout["scene_seed"]  # [B, T]
    assert done.any(dim=1).all()  # every env ended at least one episode in 8 control steps
    for t in range(3):
        changed = seeds[:, t + 1] != seeds[:, t]
        assert torch.equal(changed, done[:, t]), t  # new seed exactly after a done
        restarted = rollout["done"][:, t + 1].squeeze(-1)
        assert not restarted.any()  # reset envs start afresh, not done
    env.close()


@pytest.mark.slow
@pytest.mark.parametrize("setup", SETUPS)
def test_rgb_renders_once_per_macro_step_for_the_batch(setup):
    env = make(setup, obs_mode="rgb", image_size=32, action_chunk=4)
    B = setup[1]
    env.render_count = 0
    env.set_seed(0)
    rollout = env.rollout(3, break_when_any_done=False)
    assert rollout["next", "pixels"].shape == (B, 3, 32, 32, 3)
    assert rollout["next", "pixels"].dtype == torch.uint8
    assert env.render_count == 4  # one reset + one per macro-step, for all B envs at once
    assert env.control_steps == 12
    env.close()


@pytest.mark.parametrize("setup", SETUPS)
def test_same_batch_same_episodes(setup):
    """For a fixed backend and batch, the same seeds and actions give the same episodes."""
    outs = []
    for _ in range(2):
        env = make(setup, action_chunk=2)
        gen = torch.Generator().manual_seed(0)
        td = env.reset(seed=5)
        steps = [td["observation"].clone()]
        for _ in range(3):
            action = torch.rand(env.action_spec.shape, generator=gen) * 2 - 1
            td = env.step(td.set("action", action.to(env.device)))["next"]
            steps.append(td["observation"].clone())
        outs.append(torch.stack(steps))
        env.close()
    assert torch.equal(outs[0], outs[1]), "GPU physics not deterministic for a fixed batch"


@pytest.mark.gpu
@_needs_cuda
def test_finished_envs_hold_their_action_and_stop_counting():
    """A chunk in which half the batch ends first: their reward and flags stop there.

    Reference: the same batch, seeds and actions stepped one control step at a time,
    the finished envs fed their last action (as the chunked env holds it).
    """
    B, H = 4, 4
    gpu = ("physx_cuda", B, "cuda")
    chunked = make(gpu, action_chunk=H, max_episode_steps=5)
    single = make(gpu, action_chunk=1, max_episode_steps=5)
    gen = torch.Generator().manual_seed(0)
    first, second = (torch.rand(2, B, H, chunked.action_dim, generator=gen) * 2 - 1).unbind(0)
    first, second = first.cuda(), second.cuda()
    even = torch.arange(B, device="cuda") % 2 == 0
    restart = TensorDict(
        _reset=even.unsqueeze(-1),
        scene_seed=torch.arange(B, device="cuda") + 20,
        batch_size=[B],
        device="cuda",
    )
    # 4 control steps for every env (the limit is 5), then the even envs restart
    td_c = chunked.step(chunked.reset(seed=3).set("action", first))["next"]
    td_s = single.reset(seed=3)
    for h in range(H):
        td_s = single.step(td_s.set("action", first[:, h]))["next"]
    assert not td_c["done"].any() and torch.equal(td_c["observation"], td_s["observation"])
    td_c, td_s = chunked.reset(restart.clone()), single.reset(restart.clone())
    # the odd envs end after one control step of the next chunk, the even ones run on
    out = chunked.step(td_c.set("action", second))["next"]
    reward = torch.zeros(B, device="cuda")
    done = torch.zeros(B, dtype=torch.bool, device="cuda")
    held = second[:, 0]
    for h in range(H):
        a = torch.where(done.unsqueeze(-1), held, second[:, h])
        step = single.step(td_s.set("action", a))["next"]
        reward = reward + torch.where(done, 0.0, step["reward"].squeeze(-1))
        done = done | step["done"].squeeze(-1)
        held, td_s = a, step
    assert done[~even].all() and not done[even].any()
    assert torch.equal(out["reward"].squeeze(-1), reward)
    assert torch.equal(out["done"].squeeze(-1), done)
    assert torch.equal(out["truncated"].squeeze(-1), done)
    assert torch.equal(out["observation"], td_s["observation"])
    chunked.close()
    single.close()


@pytest.mark.slow
@pytest.mark.parametrize("setup", SETUPS)
def test_wam_env_history_stays_on_the_env_device(setup):
    from torchrl_wamopd.models import FrameAutoencoder, WAMConfig
    from torchrl_wamopd.transforms import make_wam_env

    cfg = WAMConfig(
        num_blocks=1, width=32, num_heads=2, history=2, chunk=4, action_dim=8,
        latent_channels=8, latent_size=8, proprio_dim=18,
    )  # fmt: skip
    sim_backend, B, device = setup
    env = make_wam_env(
        TASK,
        codec=FrameAutoencoder().to(device),
        config=cfg,
        max_macro_steps=3,
        num_envs=B,
        sim_backend=sim_backend,
        device=device,
    )
    td = env.rand_step(env.reset(seed=0))
    for key in (("history", "latents"), ("next", "history", "latents"), ("next", "latent")):
        assert td[key].device.type == torch.device(device).type, key
        assert td[key].shape[0] == B, key
    assert td["next", "history", "latents"].shape[1] == 2
    env.close()


@pytest.mark.parametrize("setup", SETUPS)
def test_collector_without_cuda_syncs(setup):
    from torchrl_wamopd.envs import make_collector, make_env_fn

    sim_backend, B, device = setup
    env_fn = make_env_fn(TASK, num_envs=B, sim_backend=sim_backend, device=device)
    collector = make_collector(
        env_fn, frames_per_batch=4 * B, total_frames=8 * B, no_cuda_sync=True
    )
    batches = list(collector)
    collector.shutdown()
    assert [tuple(b.batch_size) for b in batches] == [(B, 4), (B, 4)]
    assert batches[0]["next", "observation"].device.type == torch.device(device).type

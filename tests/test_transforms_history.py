"""EncodeFrames + WAMHistory in a TransformedEnv, and the offline context builder agreeing with them."""

import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import Compose, EnvBase, TransformedEnv

from torchrl_wamopd.models import FrameAutoencoder, WAMConfig
from torchrl_wamopd.modules import WAMPolicy, WorldActionModel
from torchrl_wamopd.transforms import EncodeFrames, WAMHistory, build_history_contexts

S, H, A, P = 16, 2, 3, 4
CFG = WAMConfig(
    num_blocks=1, width=32, num_heads=2, history=3, chunk=H, action_dim=A,
    latent_channels=2, latent_size=4, proprio_dim=P, task_cond_dim=3,
)  # fmt: skip


class ToyChunkEnv(EnvBase):
    """Pixels brighten with the sum of actions; a stand-in with the ManiSkillEnv keys."""

    def __init__(self, batch=2):
        super().__init__(batch_size=[batch])
        b = (batch,)
        self.observation_spec = Composite(
            pixels=Bounded(0, 255, shape=(*b, S, S, 3), dtype=torch.uint8),
            proprio=Unbounded(shape=(*b, P)),
            task_cond=Unbounded(shape=(*b, 3)),
            shape=b,
        )
        self.action_spec = Bounded(-1, 1, shape=(*b, H, A))
        self.reward_spec = Unbounded(shape=(*b, 1))
        self.level = torch.zeros(batch)

    def _obs(self):
        pix = (self.level.view(-1, 1, 1, 1) * 20 + 60).clamp(0, 255).to(torch.uint8)
        return {
            "pixels": pix.expand(-1, S, S, 3).clone(),
            "proprio": self.level.view(-1, 1).expand(-1, P).clone(),
            "task_cond": torch.ones(self.batch_size[0], 3),
        }

    def _reset(self, td):
        self.level = torch.zeros(self.batch_size)
        return TensorDict(
            {**self._obs(), "done": torch.zeros(*self.batch_size, 1, dtype=torch.bool)},
            self.batch_size,
        )

    def _step(self, td):
        self.level = self.level + td["action"].sum(dim=(-1, -2))
        out = {
            **self._obs(),
            "reward": torch.zeros(*self.batch_size, 1),
            "done": torch.zeros(*self.batch_size, 1, dtype=torch.bool),
        }
        return TensorDict(out, self.batch_size)

    def _set_seed(self, seed):
        return seed


def make_env(codec):
    return TransformedEnv(ToyChunkEnv(), Compose(EncodeFrames(codec), WAMHistory.from_config(CFG)))


def test_specs_and_rollout_window_matches_offline_builder():
    torch.manual_seed(0)
    codec = FrameAutoencoder(image_size=S, latent_channels=2, latent_size=4, hidden=4).freeze()
    env = make_env(codec)
    spec = env.observation_spec
    assert spec["history", "latents"].shape == (2, 3, 2, 4, 4)
    assert spec["history", "mask"].dtype == torch.bool
    policy = WAMPolicy(WorldActionModel(CFG, sampler="consistency"))
    roll = env.rollout(5, policy)
    assert roll.shape == (2, 5)
    # after the reset only the last entry is real; one more each step
    assert roll["history", "mask"][0, :, -1].all()
    assert roll["history", "mask"][0].sum(-1).tolist() == [1, 2, 3, 3, 3]
    assert roll["next", "history", "mask"][0, 0].tolist() == [False, True, True]
    # online window == offline window built from the stored macro-steps
    flat = roll[0]
    flat["episode"] = torch.zeros(5, dtype=torch.long)
    flat["macro_step"] = torch.arange(5)
    ctx = build_history_contexts(flat, history=3, codec=codec)
    assert torch.equal(ctx["history", "mask"], roll["history", "mask"][0])
    assert torch.allclose(ctx["history", "latents"], roll["history", "latents"][0], atol=1e-6)
    assert torch.allclose(ctx["history", "actions"], roll["history", "actions"][0])
    assert torch.allclose(ctx["target", "video_plan"][:, 0], roll["next", "latent"][0], atol=1e-6)
    assert torch.equal(ctx["target", "action_chunk"], roll["action"][0])


def test_partial_reset_keeps_running_windows():
    h = WAMHistory.from_config(CFG)
    prev = TensorDict(
        {
            "history": {
                "latents": torch.ones(2, 3, 2, 4, 4),
                "actions": torch.ones(2, 3, H, A),
                "mask": torch.ones(2, 3, dtype=torch.bool),
            },
            "_reset": torch.tensor([[True], [False]]),
        },
        [2],
    )
    out = h._reset(prev, TensorDict({"latent": torch.full((2, 2, 4, 4), 5.0)}, [2]))
    assert out["history", "mask"].tolist() == [[False, False, True], [True, True, True]]
    assert (
        out["history", "latents"][0, 2].eq(5).all() and out["history", "latents"][0, 0].eq(0).all()
    )
    assert out["history", "latents"][1].eq(1).all()


def test_encode_frames_on_replay_buffer():
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    codec = FrameAutoencoder(image_size=S, latent_channels=2, latent_size=4, hidden=4).freeze()
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10), batch_size=4)
    rb.append_transform(
        EncodeFrames(
            codec, in_keys=["pixels", ("next", "pixels")], out_keys=["latent", ("next", "latent")]
        )
    )
    pix = torch.randint(0, 256, (6, S, S, 3), dtype=torch.uint8)
    rb.extend(TensorDict({"pixels": pix, "next": {"pixels": pix}}, [6]))
    batch = rb.sample()
    assert batch["latent"].shape == (4, 2, 4, 4)
    assert torch.allclose(batch["latent"], codec.encode(batch["pixels"]))

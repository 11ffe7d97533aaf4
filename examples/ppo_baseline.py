"""PPO from scratch on a ManiSkill task's state observations, in one file of TorchRL parts.

The baseline OPD is read against, written CleanRL-style: a ``Collector`` rolls out a
``ProbabilisticActor`` (a TanhNormal over a tanh MLP of the state, with a learned
state-independent log-std), ``GAE`` computes advantages with a ``ValueOperator`` critic,
and ``ClipPPOLoss`` is minimised with Adam on minibatches drawn without replacement.
Hyper-parameters are ManiSkill's reference state PPO (gamma 0.8, lambda 0.9, clip 0.2,
lr 3e-4, target KL 0.1, dense normalised reward, joint-delta control), as in
:mod:`torchrl_wamopd.baselines.ppo`, whose ``train_ppo`` adds checkpoints, resuming
and several env processes. The trained policy (its deterministic, squashed mean) is
then evaluated on held-out scene seeds 1000000, 1000001, ... .

    .venv/bin/python examples/ppo_baseline.py --task PushCube-v1 --frames 100000
    .venv/bin/python examples/ppo_baseline.py --frames 128 --frames-per-batch 64 --eval-seeds 2
"""

import argparse
import math

import torch
from tensordict import TensorDict
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs import Compose, ExplorationType, RewardSum, StepCounter, TransformedEnv
from torchrl.envs.utils import set_exploration_type, step_mdp
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from torchrl_wamopd.envs import ManiSkillEnv
from torchrl_wamopd.evaluation.runner import rebuild_scene
from torchrl_wamopd.utils.gc_freeze import freeze_long_lived

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--task", default="PushCube-v1")
parser.add_argument("--frames", type=int, default=100_000, help="training env control steps")
parser.add_argument("--frames-per-batch", type=int, default=2000, help="control steps per update")
parser.add_argument("--epochs", type=int, default=4, help="passes over each batch")
parser.add_argument("--minibatches", type=int, default=32, help="minibatches per pass")
parser.add_argument("--eval-seeds", type=int, default=8, help="held-out scenes 1000000, ...")
parser.add_argument("--seed", type=int, default=1, help="networks, actions, training scenes")
args = parser.parse_args()
freeze_long_lived()  # ManiSkill's gc.collect() at each scene build then skips the imports
torch.set_num_threads(1)  # one thread: the simulator shares the core, and runs repeat exactly
torch.manual_seed(args.seed)  # network init, action sampling, minibatch permutations

# -- config: ManiSkill's reference state PPO ------------------------------------------------
GAMMA, LAMBDA, CLIP, LR, MAX_GRAD_NORM, TARGET_KL, HIDDEN = 0.8, 0.9, 0.2, 3e-4, 0.5, 0.1, 256
minibatch = args.frames_per_batch // args.minibatches
if minibatch < 1:
    raise ValueError(
        f"--frames-per-batch {args.frames_per_batch} < --minibatches {args.minibatches}"
    )


# -- build: env factory, actor, critic, collector, GAE, loss, buffer, optimiser --------------
def make_env():
    """One state env with dense reward; episodes end on success or at the task's limit."""
    env = ManiSkillEnv(args.task, obs_mode="state", control_mode="pd_joint_delta_pos",
                       reward_mode="normalized_dense")  # fmt: skip
    return TransformedEnv(env, Compose(RewardSum(), StepCounter()))


def mlp(in_features: int, out_features: int, last_std: float) -> MLP:
    """3 x 256 tanh MLP with orthogonal init (CleanRL's ``layer_init``)."""
    net = MLP(in_features=in_features, out_features=out_features, num_cells=[HIDDEN] * 3,
              activation_class=nn.Tanh)  # fmt: skip
    linears = [m for m in net.modules() if isinstance(m, nn.Linear)]
    for layer, std in zip(linears, [math.sqrt(2)] * (len(linears) - 1) + [last_std]):
        nn.init.orthogonal_(layer.weight, std)
        nn.init.zeros_(layer.bias)
    return net


eval_env = make_env()
obs_dim = eval_env.observation_spec["observation"].shape[-1]
space = eval_env.full_action_spec[eval_env.action_key].space
# one bound per action dimension (the spec's are per env of the batch)
low, high = space.low.reshape(-1, space.low.shape[-1])[0], space.high.reshape(-1, space.high.shape[-1])[0]  # fmt: skip
action_dim = low.numel()
actor = ProbabilisticActor(
    TensorDictModule(
        nn.Sequential(
            mlp(obs_dim, action_dim, 0.01 * math.sqrt(2)),
            AddStateIndependentNormalScale(action_dim, init_value=-0.5),  # log-std, learned
        ),
        in_keys=["observation"],
        out_keys=["loc", "scale"],
    ),
    in_keys=["loc", "scale"],
    distribution_class=TanhNormal,  # squashed, so log-probs are those of the executed actions
    distribution_kwargs={"low": low, "high": high},
    return_log_prob=True,
)
critic = ValueOperator(mlp(obs_dim, 1, 1.0), in_keys=["observation"])

collector = Collector(make_env, actor, frames_per_batch=args.frames_per_batch,
                      total_frames=args.frames, auto_register_policy_transforms=False)  # fmt: skip
# The collector reset its env at construction on an unseeded scene: seed it, reset again.
collector.set_seed(args.seed)
collector.reset()
gae = GAE(gamma=GAMMA, lmbda=LAMBDA, value_network=critic, average_gae=False)
# CleanRL's value loss is 0.5 * vf_coef * (V - R)^2 with vf_coef 0.5; TorchRL's "l2" has no 1/2
loss_fn = ClipPPOLoss(actor, critic, clip_epsilon=CLIP, entropy_bonus=False, critic_coeff=0.25,
                      loss_critic_type="l2", normalize_advantage=True)  # fmt: skip
buffer = TensorDictReplayBuffer(
    storage=LazyTensorStorage(args.frames_per_batch),
    sampler=SamplerWithoutReplacement(drop_last=True),
    batch_size=minibatch,
)
params = list(loss_fn.parameters())
optim = torch.optim.Adam(params, lr=LR, eps=1e-5)

# -- loop: collect, GAE, epochs of minibatch updates (stopped early by the target KL) --------
frames = 0
for update, data in enumerate(collector, start=1):
    frames += data.numel()
    done = data["next", "done"]
    ended = int(done.sum())
    ep_return = float(data["next", "episode_reward"][done].mean()) if ended else float("nan")
    with torch.no_grad():
        gae(data)  # writes "advantage" and "value_target"
    buffer.empty()
    buffer.extend(data.reshape(-1))
    stats = {"loss_objective": 0.0, "loss_critic": 0.0, "kl_approx": 0.0, "clip_fraction": 0.0}
    steps = 0
    for _epoch in range(args.epochs):
        epoch_kl = 0.0
        for _ in range(args.minibatches):
            losses = loss_fn(buffer.sample())
            total = losses["loss_objective"] + losses["loss_critic"]
            optim.zero_grad()
            total.backward()
            nn.utils.clip_grad_norm_(params, MAX_GRAD_NORM)
            optim.step()
            steps += 1
            epoch_kl += float(losses["kl_approx"].detach())
            for k in stats:
                stats[k] += float(losses[k].detach())
        if epoch_kl / args.minibatches > TARGET_KL:  # ManiSkill's rule: skip the other epochs
            break
    collector.update_policy_weights_()
    mean = {k: v / steps for k, v in stats.items()}
    if not all(math.isfinite(v) for v in mean.values()):
        raise FloatingPointError(f"non-finite PPO loss at update {update}: {mean}")
    print(f"update {update:3d} frames {frames:7d} steps {steps:3d} "
          f"loss_objective={mean['loss_objective']:.5f} loss_critic={mean['loss_critic']:.5f} "
          f"kl={mean['kl_approx']:.4f} clip={mean['clip_fraction']:.3f} "
          f"episodes={ended} return={ep_return:.3f}")  # fmt: skip
collector.shutdown()

# -- evaluation: the deterministic policy on held-out scene seeds ----------------------------
seeds = list(range(1_000_000, 1_000_000 + args.eval_seeds))
successes = []
with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
    for seed in seeds:
        # a fresh physics scene: ManiSkill's CPU sim otherwise carries state across resets
        rebuild_scene(eval_env, seed)
        td = eval_env.reset(TensorDict({"scene_seed": torch.tensor([seed])}, batch_size=[1]))
        success = False
        for _ in range(1000):  # the task's episode limit ends it first
            td = eval_env.step(actor(td))
            # ("info", "success") is latched over the episode; read it before the next step
            success = success or bool(td["next", "info", "success"].any())
            if bool(td["next", "done"].any()):
                break
            td = step_mdp(td)
        successes.append(success)
eval_env.close()
rate = sum(successes) / len(successes)
print(f"{args.task}: PPO from scratch, {frames} frames, seed {args.seed}")
print(f"eval on {len(seeds)} held-out scene seeds {seeds[0]}..{seeds[-1]}: "
      f"success_rate={rate:.3f} ({sum(successes)}/{len(seeds)})")  # fmt: skip

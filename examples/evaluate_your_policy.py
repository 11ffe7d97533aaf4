"""Exact-paired evaluation of your own TorchRL policy against a packaged release.

Any TensorDict module that reads the WAM env's observations and writes an ``"action"``
chunk can be compared with the released student and teacher: every policy meets the
same scene seeds, the same initial states and (for policies that take noise) the same
locked noise, so per-unit outcomes pair exactly and the exact McNemar test applies.

Here "your policy" is a small scripted controller: it holds the arm still. Replace
``HoldStill`` with your own network.

    .venv/bin/python examples/evaluate_your_policy.py --task PushCube-v1 --scenes 10
"""

import argparse

import torch
from tensordict.nn import TensorDictModule

from torchrl_wamopd.evaluation import PairedSpec, paired_evaluate
from torchrl_wamopd.releases import Release
from torchrl_wamopd.utils.gc_freeze import freeze_long_lived

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--task", default="PushCube-v1")
parser.add_argument("--scenes", type=int, default=10, help="held-out scene seeds 1000000, ...")
parser.add_argument("--banks", type=int, nargs="+", default=[0, 1], help="locked noise banks")
parser.add_argument("--max-macro-steps", type=int, default=None, help="default: the release's")
args = parser.parse_args()
freeze_long_lived()
torch.set_num_threads(1)

# -- the packaged pair, each at the temperature its card records ------------------------------
release = Release.load(args.task)
chunk, action_dim = release.student.config.chunk, release.student.config.action_dim


class HoldStill(torch.nn.Module):
    """Your policy: proprio [*B, P] -> a chunk of zero joint deltas [*B, H, A]."""

    def forward(self, proprio: torch.Tensor) -> torch.Tensor:
        return proprio.new_zeros(*proprio.shape[:-1], chunk, action_dim)


policies = {
    "released": release.policy("student"),  # the reference: others are compared with it
    "teacher": release.policy("teacher"),
    "yours": TensorDictModule(HoldStill(), in_keys=["proprio"], out_keys=["action"]),
}

# -- evaluate: one env factory, exactly paired units ------------------------------------------
horizon = args.max_macro_steps or release.horizon
spec = PairedSpec(
    release.env_fn(max_macro_steps=horizon),
    seeds=range(1_000_000, 1_000_000 + args.scenes),
    noise_banks=args.banks,
    max_macro_steps=horizon,
    task=release.task,
)
result = paired_evaluate(policies, spec)

# -- report: success, and each policy against the released student ----------------------------
print(f"{release.task}: {len(result.units)} units "
      f"(teacher at noise {release.noise_scale('teacher'):g}, "
      f"released at {release.noise_scale('student'):g})")  # fmt: skip
for name in policies:
    line = f"  {name:9s} success {100 * result.success_rate(name):5.1f} %"
    if name != "released":
        c = result.compare(name)
        lo, hi = c["ci_low"], c["ci_high"]
        line += (f"  vs released {100 * c['difference']:+.1f} pp, exact McNemar p = "
                 f"{c['mcnemar_p']:.3g}, 95 % CI [{100 * lo:+.1f}, {100 * hi:+.1f}] pp")  # fmt: skip
    print(line)

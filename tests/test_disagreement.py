"""On-policy disagreement on the real ManiSkill env (PushCube rgb, tiny WAM, CPU)."""

import copy

import pytest
import torch

from torchrl_wamopd.evaluation import OnPolicyDisagreement, on_policy_disagreement
from torchrl_wamopd.models import FrameAutoencoder, WAMConfig
from torchrl_wamopd.modules import WorldActionModel
from torchrl_wamopd.transforms import make_wam_env

CFG = WAMConfig(num_blocks=1, width=32, num_heads=2, history=2, chunk=4, action_dim=8,
                latent_channels=8, latent_size=8, proprio_dim=18, patch_size=4)  # fmt: skip
STEPS = 3
SEEDS = [11, 12]


@pytest.fixture(scope="module")
def env():
    torch.manual_seed(0)
    e = make_wam_env("PushCube-v1", codec=FrameAutoencoder(hidden=4).freeze(), config=CFG,
                     max_macro_steps=STEPS)  # fmt: skip
    yield e
    e.close()


@pytest.fixture(scope="module")
def teacher():
    torch.manual_seed(0)
    return WorldActionModel(CFG, sampler="euler", video_steps=2, action_steps=2)


def _measure(student, teacher, env, **kw):
    return on_policy_disagreement(
        student, teacher, lambda: env, SEEDS, max_macro_steps=STEPS, close_envs=False, **kw
    )


def test_teacher_against_itself_with_shared_noise_is_zero(env, teacher):
    d = _measure(teacher, teacher, env, num_teacher_draws=1, teacher_noise="shared")
    assert isinstance(d, OnPolicyDisagreement)
    assert d.num_contexts == len(SEEDS) * STEPS == len(d.per_context_action)
    assert [c[::2] for c in d.contexts] == [(s, k) for s in SEEDS for k in range(STEPS)]
    assert d.action <= 1e-10 and d.plan <= 1e-10
    assert d.action_floor is None and d.teacher_noise == "shared"
    assert set(d.to_dict()) >= {"action", "plan", "num_contexts", "per_context_action"}


def test_perturbed_student_disagrees_more(env, teacher):
    student = copy.deepcopy(teacher)
    g = torch.Generator().manual_seed(3)
    with torch.no_grad():
        for p in student.network.parameters():
            p.add_(0.05 * torch.randn(p.shape, generator=g))
    d = _measure(student, teacher, env, num_teacher_draws=1, teacher_noise="shared")
    assert d.num_contexts == len(SEEDS) * STEPS
    assert d.action > 1e-3 and d.plan > 1e-3
    assert all(a > 0 for a in d.per_context_action)
    # independent teacher draws: the teacher is not at zero against itself any more, and
    # the K-draw floor (teacher spread / K) says how much of that no student can remove
    indep = _measure(teacher, teacher, env, num_teacher_draws=2, banks=[0])
    assert indep.action > 0 and indep.action_floor is not None and indep.action_floor > 0
    # the spread is K x the floor, and a teacher-like sampler's level is spread x (1 + 1/K)
    assert indep.action_spread == pytest.approx(2 * indep.action_floor)
    assert indep.teacher_level == pytest.approx(1.5 * indep.action_spread)
    assert d.action_spread is None and d.teacher_level is None


def test_bad_arguments_are_named(env, teacher):
    with pytest.raises(ValueError, match="num_teacher_draws=1"):
        _measure(teacher, teacher, env, num_teacher_draws=4, teacher_noise="shared")
    with pytest.raises(ValueError, match="teacher_noise must be one of"):
        _measure(teacher, teacher, env, teacher_noise="paired")
    with pytest.raises(TypeError, match="student must be a WorldActionModel"):
        _measure(torch.nn.Linear(2, 2), teacher, env)

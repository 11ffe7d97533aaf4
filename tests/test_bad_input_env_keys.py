"""The env refuses misuse (real ManiSkill, CPU, one env); keys and seeds are injective.

Misuse raises TorchRL's usual types: ``RuntimeError`` for a call out of order,
``TypeError`` for a value of the wrong type, ``ValueError`` for one out of range or of
the wrong shape, ``KeyError`` for a missing entry; each message names the key.
"""

import hashlib

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_wamopd.modules.noise_bank import LockedNoiseBank
from torchrl_wamopd.utils.keys import encode_parts, path_component


@pytest.fixture(scope="module")
def env():
    from torchrl_wamopd.envs import ManiSkillEnv

    env = ManiSkillEnv("PushCube-v1", obs_mode="state", action_chunk=2)
    yield env
    env.close()


def _act(shape, dtype=torch.float32):
    return TensorDict({"action": torch.zeros(shape, dtype=dtype)}, [1])


def test_step_before_the_first_reset_is_refused():
    from torchrl_wamopd.envs import ManiSkillEnv

    env = ManiSkillEnv("PushCube-v1", obs_mode="state")
    try:
        for call in (lambda: env.step(_act((1, 8))), lambda: env.rand_step()):
            with pytest.raises(RuntimeError, match=r"PushCube-v1\): step\(\) before reset"):
                call()
        env.reset(seed=1)
        env.rand_step()  # fine once reset
    finally:
        env.close()
    for call, name in [(lambda: env.step(_act((1, 8))), "step"), (env.reset, "reset"),
                       (lambda: env.rollout(2), "reset")]:  # fmt: skip
        with pytest.raises(RuntimeError, match=rf"PushCube-v1\): {name}\(\) after close"):
            call()
    env.close()  # closing twice is harmless


SEEDS = [
    (1.5, TypeError), ("3", TypeError), (b"3", TypeError), (True, TypeError),
    (np.float64(3), TypeError), ([1.5], TypeError), (["a"], TypeError), ({"s": 1}, TypeError),
    ([], TypeError), (torch.tensor([1.5]), TypeError), (torch.tensor([True]), TypeError),
    (-1, ValueError), (2**32, ValueError), (2**70, ValueError), ([2**70], ValueError),
    (np.array([-3]), ValueError), (torch.tensor([-2]), ValueError), ([1, 2], ValueError),
    (2**32 - 1, None), (np.int64(7), None), (torch.tensor([9]), None), ([11], None),
]  # fmt: skip


@pytest.mark.parametrize("seed, error", SEEDS, ids=[repr(s)[:20] for s, _ in SEEDS])
def test_reset_seeds_of_the_wrong_type_or_range(env, seed, error):
    if error is None:
        td = env.reset(seed=seed)
        assert td["scene_seed"].dtype == torch.int64
        return
    with pytest.raises(error, match="reset seed"):
        env.reset(seed=seed)


@pytest.mark.parametrize("value, error, words", [
    (torch.tensor([2.5]), TypeError, "'scene_seed' must be an integer tensor"),
    (torch.tensor([True]), TypeError, "'scene_seed' must be an integer tensor"),
    (torch.tensor([[1, 2]]), ValueError, "'scene_seed' has shape"),
    (torch.tensor([-1]), ValueError, "'scene_seed' must be in"),
])  # fmt: skip
def test_reset_scene_seed_entries_are_checked(env, value, error, words):
    with pytest.raises(error, match=words):
        env.reset(TensorDict({"scene_seed": value}, [1]))


ACTIONS = [
    ((1, 2, 7), torch.float32, ValueError, r"'action' has shape \(1, 2, 7\), expected \(1, 2, 8\)"),
    ((1, 8), torch.float32, ValueError, r"'action' has shape \(1, 8\), expected"),
    ((1, 3, 8), torch.float32, ValueError, r"'action' has shape \(1, 3, 8\)"),
    ((1, 16), torch.float32, ValueError, r"'action' has shape \(1, 16\)"),
    ((1, 2, 8), torch.int64, TypeError, "'action' must be a floating-point tensor"),
    ((1, 2, 8), torch.bool, TypeError, "'action' must be a floating-point tensor"),
    ((1, 2, 8), torch.uint8, TypeError, "'action' must be a floating-point tensor"),
]  # fmt: skip


@pytest.mark.parametrize("shape, dtype, error, words", ACTIONS)
def test_actions_of_the_wrong_shape_or_dtype(env, shape, dtype, error, words):
    env.reset(seed=0)
    td = TensorDict({"action": torch.zeros(shape, dtype=dtype)}, [1])
    with pytest.raises(error, match=words):
        env.step(td)


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_actions(env, bad):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="'action' contains NaN or inf"):
        env.step(TensorDict({"action": torch.full((1, 2, 8), bad)}, [1]))


def test_a_missing_action_is_a_key_error(env):
    env.reset(seed=0)
    with pytest.raises(KeyError, match="'action' is missing"):
        env.step(TensorDict({}, [1]))


# ---------------------------------------------------------------------- keys
PAIRS = [
    (("ab", "c"), ("a", "bc")),
    (("a|b", "c"), ("a", "b|c")),
    (("a", ""), ("", "a")),
    (("a",), ("a", "")),
    ((1, "2"), ("1", 2)),
    ((b"x", "x"), ("x", b"x")),
    (("12", 3), ("1", 23)),
    (("\x00", "a"), ("", "\x00a")),
]  # fmt: skip


@pytest.mark.parametrize("a, b", PAIRS)
def test_encode_parts_is_injective_on_adversarial_tuples(a, b):
    assert encode_parts(*a) != encode_parts(*b)
    assert encode_parts(*a) == encode_parts(*a)


@pytest.mark.parametrize("bad", [1.5, None, True, ["a"]])
def test_encode_parts_refuses_other_types_naming_them(bad):
    with pytest.raises(TypeError, match=type(bad).__name__):
        encode_parts("a", bad)


NAMES = [("a/b", "a%2Fb"), ("a/b", "a_b"), ("..", "."), ("", " "), ("a b", "a_b"),
         ("x" * 200, "x" * 201), ("~abc", "abc"), ("PushCube-v1", "pushcube-v1")]  # fmt: skip


@pytest.mark.parametrize("a, b", NAMES)
def test_path_components_never_meet_and_stay_in_their_folder(a, b):
    pa, pb = path_component(a), path_component(b)
    assert pa != pb
    for p in (pa, pb):
        assert "/" not in p and p not in ("", ".", "..")


@pytest.mark.parametrize("name", ["PushCube-v1", "DrawSVG-v1", "a" * 64, "f0e1d2"])
def test_plain_names_keep_their_path(name):
    assert path_component(name) == name


BANKS = [
    (("a|b", 0, "r"), ("a", "b|0", "r")),
    (("T", "0|x", "r"), ("T|0", "x", "r")),
    (("T", 0, "a|b"), ("T", "0|a", "b")),
    (("T", "x", "y|z"), ("T", "x|y", "z")),
]  # fmt: skip


@pytest.mark.parametrize("a, b", BANKS)
def test_noise_bank_seeds_differ_for_names_holding_the_separator(a, b):
    def seed(task, bank, role):
        return LockedNoiseBank(task, bank).key_seed(seed=1, role=role, chunk_index=0, shape=(2,))

    assert seed(*a) != seed(*b)


@pytest.mark.parametrize("task, bank, role", [("PushCube-v1", 0, "action"),
                                              ("PickCube-v1", "calib", "video")])  # fmt: skip
def test_noise_bank_seeds_of_plain_names_are_unchanged(task, bank, role):
    text = f"{task}|{bank}|5|{role}|3|2x4"
    legacy = int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "little") & (2**63 - 1)
    seed = LockedNoiseBank(task, bank).key_seed(seed=5, role=role, chunk_index=3, shape=(2, 4))
    assert seed == legacy


def test_policy_fingerprints_do_not_mix_class_and_key_boundaries():
    from torchrl_wamopd.evaluation import policy_fingerprint

    def make(cls_name, child):
        cls = type(cls_name, (torch.nn.Module,), {})
        cls.__module__ = "m"
        m = cls()
        m.add_module(child, torch.nn.Linear(1, 1, bias=False))
        with torch.no_grad():
            getattr(m, child).weight.fill_(1.0)
        return m

    assert policy_fingerprint(make("A", "bc")) != policy_fingerprint(make("Ab", "c"))


def test_outcome_cache_names_never_meet_on_disk(tmp_path):
    from torchrl_wamopd.evaluation.cache import OutcomeCache

    cache = OutcomeCache(tmp_path)
    cache.put("a/b", "c", {"k": {"success": True}})
    other = OutcomeCache(tmp_path)
    assert other.get("a", "b/c", "k") is None
    assert other.get("a/b", "c", "k") == {"success": True}
    assert all(p.is_relative_to(tmp_path) for p in tmp_path.rglob("*"))
    cache.put("..", "x", {"k": {"success": False}})
    assert not (tmp_path.parent / "x.json").exists()

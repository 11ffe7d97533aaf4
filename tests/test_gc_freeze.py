"""Frozen imports (utils.gc_freeze) keep ManiSkill's per-scene collection cheap and complete."""

import gc
import weakref

from torchrl_wamopd.envs import ManiSkillEnv
from torchrl_wamopd.evaluation.runner import rebuild_scene
from torchrl_wamopd.utils.gc_freeze import freeze_long_lived


def test_scenes_built_after_the_freeze_are_still_freed_at_each_rebuild():
    assert gc.get_freeze_count() > 100_000  # conftest froze the imports, as the CLI does
    assert freeze_long_lived() == 0  # once per process: nothing more is frozen
    env = ManiSkillEnv("PushCube-v1")
    try:
        env.reset()
        old = weakref.ref(env.unwrapped.scene)
        assert rebuild_scene(env, 0)
        # ManiSkill's reset still holds the old scene during its own gc.collect(), with
        # or without the freeze; the next scene rebuild frees it, as unfrozen.
        assert rebuild_scene(env, 1)
        assert old() is None
        assert env.unwrapped.scene is not None
    finally:
        env.close()


def test_the_render_device_stays_up_after_the_last_rgb_env_closes():
    from torchrl_wamopd.envs import compat

    env = ManiSkillEnv("PushCube-v1", obs_mode="rgb", image_size=32)
    env.close()
    gc.collect()
    assert "cpu" in compat.held_render_devices()
    state = ManiSkillEnv("PushCube-v1")  # state mode renders nothing: nothing more is held
    assert not compat.hold_render_device(state.unwrapped)
    state.close()

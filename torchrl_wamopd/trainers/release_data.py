"""A release's training data: demos (planner or trajectory file) and shift-augmented history contexts."""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase

from torchrl_wamopd.models import FrameAutoencoder
from torchrl_wamopd.trainers.release_config import ReleaseConfig
from torchrl_wamopd.transforms.history import build_history_contexts

__all__ = ["augmented_contexts", "demo_contexts", "load_demo_data"]


def _random_shift(
    frames: torch.Tensor,
    max_shift: int,
    gen: torch.Generator | None = None,
    *,
    offsets: tuple[torch.Tensor, torch.Tensor] | None = None,
) -> torch.Tensor:
    """DrQ-style random shift of uint8 ``[N, S, S, 3]`` frames (replicate padding).

    ``offsets``: per-frame ``(dx, dy)`` in ``[0, 2 * max_shift]`` (drawn from ``gen``
    when absent), so that several frames can share one shift.
    """
    if max_shift <= 0:
        return frames
    n, s = frames.shape[0], frames.shape[1]
    x = frames.permute(0, 3, 1, 2).float()
    x = torch.nn.functional.pad(x, (max_shift,) * 4, mode="replicate")
    if offsets is None:
        offsets = (
            torch.randint(0, 2 * max_shift + 1, (n,), generator=gen),
            torch.randint(0, 2 * max_shift + 1, (n,), generator=gen),
        )
    dx, dy = offsets
    out = torch.stack([x[i, :, dy[i] : dy[i] + s, dx[i] : dx[i] + s] for i in range(n)])
    return out.permute(0, 2, 3, 1).round().clamp(0, 255).to(torch.uint8)


@torch.no_grad()
def augmented_contexts(
    demos: TensorDictBase,
    codec: FrameAutoencoder,
    *,
    history: int,
    copies: int = 1,
    max_shift: int = 0,
    seed: int = 0,
    shift_mode: str = "episode",
) -> TensorDict:
    """Training contexts (history + targets) from demo macro-steps, with shift augmentation.

    Copy 0 is un-augmented; copies ``1..copies-1`` shift frames by up to ``max_shift``
    px before encoding: with ``shift_mode="episode"`` one shift per episode and copy,
    shared by all its frames (a context's history, current and next frame move
    together, as a camera offset would); with ``"frame"`` every frame independently
    (which turns the next-frame target into noise; kept to reproduce old releases).

    Examples:
        >>> demos = TensorDict({"pixels": torch.zeros(3, 16, 16, 3, dtype=torch.uint8),
        ...     ("next", "pixels"): torch.zeros(3, 16, 16, 3, dtype=torch.uint8),
        ...     "action": torch.zeros(3, 2, 8), "episode": torch.zeros(3, dtype=torch.long),
        ...     "macro_step": torch.arange(3), "proprio": torch.zeros(3, 18),
        ...     "task_cond": torch.zeros(3, 3)}, [3])
        >>> codec = FrameAutoencoder(image_size=16, latent_channels=2, latent_size=4, hidden=4)
        >>> augmented_contexts(demos, codec, history=2, copies=2, max_shift=2).shape
        torch.Size([6])
    """
    if shift_mode not in ("episode", "frame"):
        raise ValueError(f"shift_mode must be 'episode' or 'frame', got {shift_mode!r}")
    gen = torch.Generator().manual_seed(seed)
    keep = [k for k in ("action", "episode", "macro_step", "proprio", "task_cond", "scene_seed",
                        "action_mask") if k in demos.keys()]  # fmt: skip
    out = []
    for c in range(copies):
        shift = 0 if c == 0 else max_shift
        data = demos.select(*keep).clone()
        offsets = None
        if shift_mode == "episode" and shift > 0:
            episodes, inverse = torch.unique(demos["episode"].reshape(-1), return_inverse=True)
            d = torch.randint(0, 2 * shift + 1, (2, episodes.numel()), generator=gen)
            offsets = (d[0][inverse], d[1][inverse])
        for key, out_key in (("pixels", "latent"), (("next", "pixels"), ("next", "latent"))):
            data.set(out_key, codec.encode(_random_shift(demos[key], shift, gen, offsets=offsets)))
        ctx = build_history_contexts(data, history=history)
        if "action_mask" in data.keys():
            ctx.set("action_mask", data["action_mask"])
        out.append(ctx)
    return torch.cat(out, 0)


def load_demo_data(config: ReleaseConfig, demos_dir: str | Path, *, progress: bool = True):
    """The first ``config.demos.num_demos`` demo episodes at ``demos_dir`` (generated there if absent).

    With ``config.demos.demo_file`` (a ManiSkill trajectory ``.h5``) the episodes are
    that file's, replayed into ``demos_dir`` once
    (:func:`~torchrl_wamopd.envs.trajectory_demos.import_maniskill_demos`) instead of
    planned; demos already there are reused only if they came from that file, unchanged.

    Args:
        config: the release's config (task, demo count and seed, chunk, image size,
            camera, control-step limit, demo file).
        demos_dir: the demo folder (``demos.json`` + replay buffer).

    Keyword Args:
        progress: show a progress bar while generating.

    Returns:
        ``(demos [N] macro-steps, metadata)``.

    Raises:
        ValueError: existing demos were made with other settings or hold too few
            episodes (the message names the mismatch).
        TrajectoryFileError: ``config.demos.demo_file`` is unusable or too few of its
            episodes reproduce (a ``ValueError``; the message names the file).

    Examples:
        >>> import json, tempfile
        >>> folder = Path(tempfile.mkdtemp())
        >>> _ = (folder / "demos.json").write_text(json.dumps({"task": "PullCube-v1"}))
        >>> load_demo_data(ReleaseConfig(task="PushCube-v1"), folder)  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: demos at ... have task='PullCube-v1', config wants 'PushCube-v1'
    """
    from torchrl_wamopd.envs.demos import generate_demos, load_demos, read_demo_metadata

    cfg, demos_dir = config, Path(demos_dir)
    if (demos_dir / "demos.json").exists():
        meta = read_demo_metadata(demos_dir)
        for k, want in (
            ("task", cfg.task),
            ("action_chunk", cfg.action_chunk),
            ("image_size", cfg.image_size),
            ("camera_fov", cfg.camera_fov),
            ("max_steps", cfg.demos.demo_max_steps),
            ("demo_file", cfg.demos.demo_file),
        ):
            if meta.get(k) != want:
                raise ValueError(
                    f"demos at {demos_dir} have {k}={meta.get(k)!r}, config wants {want!r}"
                )
        if cfg.demos.demo_file is not None:
            _check_unchanged(cfg.demos.demo_file, meta, demos_dir)
        if meta["num_episodes"] < cfg.demos.num_demos:
            raise ValueError(
                f"demos at {demos_dir} hold {meta['num_episodes']} < {cfg.demos.num_demos} episodes"
            )
        rb = load_demos(demos_dir)
    elif cfg.demos.demo_file is not None:
        from torchrl_wamopd.envs.trajectory_demos import import_maniskill_demos

        rb = import_maniskill_demos(cfg.demos.demo_file, out_dir=demos_dir, task=cfg.task,
                                    num_episodes=cfg.demos.num_demos, action_chunk=cfg.action_chunk,
                                    image_size=cfg.image_size, camera_fov=cfg.camera_fov,
                                    max_steps=cfg.demos.demo_max_steps, progress=progress)  # fmt: skip
        meta = read_demo_metadata(demos_dir)
    else:
        rb = generate_demos(cfg.task, cfg.demos.num_demos, out_dir=demos_dir, action_chunk=cfg.action_chunk,
                            image_size=cfg.image_size, camera_fov=cfg.camera_fov, seed=cfg.demos.demo_seed,
                            max_steps=cfg.demos.demo_max_steps, progress=progress)  # fmt: skip
        meta = read_demo_metadata(demos_dir)
    demos = rb[:]
    keep = torch.unique(demos["episode"])[: cfg.demos.num_demos]
    return demos[torch.isin(demos["episode"], keep)], meta


def _check_unchanged(demo_file: str, meta: dict, demos_dir: Path) -> None:
    """The trajectory file's bytes are those its demos at ``demos_dir`` were replayed from."""
    from torchrl_wamopd.envs.trajectory_files import TrajectoryFileError, file_sha256

    want = (meta.get("source") or {}).get("sha256")
    try:
        now = file_sha256(demo_file)
    except OSError as err:
        raise TrajectoryFileError(demo_file, f"unreadable ({err})") from err
    if now != want:
        raise TrajectoryFileError(
            demo_file, f"changed since its demos at {demos_dir} were replayed from it (sha256 "
                       f"{now[:12]}..., they record {str(want)[:12]}...); remove {demos_dir} to "
                       "replay it again"
        )  # fmt: skip


def demo_contexts(
    config: ReleaseConfig, demos: TensorDictBase, codec: FrameAutoencoder
) -> TensorDict:
    """Augmented training contexts of the release (see :func:`augmented_contexts`).

    ``config.teacher.augment_copies`` copies (the first un-augmented), shifted by up to
    ``config.teacher.pixel_shift`` px, with ``config.model.history`` past frames.

    Examples:
        >>> demos = TensorDict({"pixels": torch.zeros(3, 16, 16, 3, dtype=torch.uint8),
        ...     ("next", "pixels"): torch.zeros(3, 16, 16, 3, dtype=torch.uint8),
        ...     "action": torch.zeros(3, 2, 8), "episode": torch.zeros(3, dtype=torch.long),
        ...     "macro_step": torch.arange(3), "proprio": torch.zeros(3, 18),
        ...     "task_cond": torch.zeros(3, 3)}, [3])
        >>> cfg = ReleaseConfig(image_size=16, codec={"latent_channels": 2, "latent_size": 4,
        ...     "codec_hidden": 4}, teacher={"augment_copies": 3, "pixel_shift": 2})
        >>> ctx = demo_contexts(cfg, demos, FrameAutoencoder(cfg.codec_config()))
        >>> ctx.shape, ctx["history", "latents"].shape[1:]
        (torch.Size([9]), torch.Size([2, 2, 4, 4]))
    """
    return augmented_contexts(demos, codec, history=config.model.history, copies=config.teacher.augment_copies,
                              max_shift=config.teacher.pixel_shift, seed=config.seed,
                              shift_mode=config.teacher.shift_mode)  # fmt: skip

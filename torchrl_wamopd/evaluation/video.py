"""Roll-out videos of a paired evaluation: the real frames beside the decoded plan.

:class:`EpisodeVideoRecorder` is an ``on_step`` hook for
:func:`~torchrl_wamopd.evaluation.paired_evaluate`: for the first ``max_units`` units it
keeps, for every policy and macro-step, the real frame rendered after the chunk and,
for a World Action Model, its decoded plan for that same moment (the last frame of
``"video_plan"``), side by side. :meth:`EpisodeVideoRecorder.save` writes one mp4 per
(unit, policy), or hands each clip to a TorchRL logger
(``logger.log_video(name, video)``: ``CSVLogger``, ``TensorboardLogger``,
``WandbLogger``).

mp4 files are written with ``imageio`` and the ffmpeg binary of ``imageio-ffmpeg``,
ManiSkill's own video path (both are ManiSkill dependencies). TorchRL's
``CSVLogger(video_format="mp4")`` needs ``torchcodec`` and the system's FFmpeg
libraries, which a CPU machine set up by ``make install`` does not have; pass such a
logger as ``logger=`` where it works.

:func:`record_videos` runs the first units again, serially, with the recorder: a unit's
outcome depends only on the unit (scene seed, locked noise, ``fresh_scene``), so these
are the episodes of the evaluation, whatever backend ran it.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from torchrl_wamopd.evaluation.plan_strips import to_uint8_frames

__all__ = ["EpisodeVideoRecorder", "read_mp4", "record_model_videos", "record_videos", "write_mp4"]


def _even(frames: np.ndarray) -> np.ndarray:
    """Pad ``[T, H, W, 3]`` with black to even ``H`` and ``W`` (H.264's 4:2:0 needs them)."""
    _, h, w, _ = frames.shape
    if h % 2 == 0 and w % 2 == 0:
        return frames
    return np.pad(frames, ((0, 0), (0, h % 2), (0, w % 2), (0, 0)))


def write_mp4(path: str | Path, frames: Any, *, fps: int = 5) -> Path:
    """Write uint8 ``[T, H, W, 3]`` frames (odd sizes padded to even) as an H.264 mp4.

    Examples:
        >>> import tempfile
        >>> p = write_mp4(Path(tempfile.mkdtemp()) / "v.mp4", np.zeros((3, 16, 32, 3), np.uint8))
        >>> read_mp4(p).shape
        (3, 16, 32, 3)
    """
    import imageio.v2 as imageio

    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8 or not len(frames):
        raise ValueError(
            f"write_mp4 needs uint8 frames [T, H, W, 3] with T >= 1, got "
            f"{frames.dtype} {tuple(frames.shape)} for {path}"
        )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    # macro_block_size=2: imageio would otherwise resize frames to multiples of 16
    with imageio.get_writer(tmp, fps=fps, codec="libx264", macro_block_size=2,
                            pixelformat="yuv420p", quality=None,
                            output_params=["-crf", "18"]) as writer:  # fmt: skip
        for frame in _even(frames):
            writer.append_data(frame)
    tmp.replace(path)  # a crash leaves no half-written video under the final name
    return path


def read_mp4(path: str | Path) -> np.ndarray:
    """The frames of a video file, uint8 ``[T, H, W, 3]``."""
    import imageio.v2 as imageio

    with imageio.get_reader(Path(path)) as reader:
        return np.stack([np.asarray(f) for f in reader])


def _resize(frame: np.ndarray, h: int, w: int) -> np.ndarray:
    if frame.shape[-3:-1] == (h, w):
        return frame
    t = torch.as_tensor(frame).movedim(-1, -3).float()
    t = torch.nn.functional.interpolate(t, size=(h, w), mode="nearest")
    return t.round().clamp(0, 255).to(torch.uint8).movedim(-3, -1).numpy()


class EpisodeVideoRecorder:
    """``on_step`` hook that records every policy's episode on the first units as video.

    Each frame is ``[real frame after the chunk | decoded plan for it]`` (the plan panel
    only when the step TensorDict holds ``plan_key`` and ``decode`` is given); an
    episode of ``T`` macro-steps gives ``T`` frames.

    Args:
        decode: normalised latents ``[B, C, h, w]`` -> frames (the codec's ``decode``:
            float ``[B, 3, S, S]`` in [0, 1], or uint8 ``[B, S, S, 3]``); ``None``: the
            real frames only.

    Keyword Args:
        max_units: units recorded (the first ones seen; every policy of each).
        plan_key: the policy's plan in the step TensorDict (``[B, F, C, h, w]``).
        frame_key: the real frame after the chunk.

    Examples:
        >>> from tensordict import TensorDict
        >>> rec = EpisodeVideoRecorder(decode=lambda z: z[:, :3].sigmoid(), max_units=1)
        >>> td = TensorDict({"video_plan": torch.zeros(1, 1, 3, 4, 4),
        ...                  ("next", "pixels"): torch.zeros(1, 4, 4, 3, dtype=torch.uint8)}, [1])
        >>> for k in range(3):
        ...     rec(task="T", seed=0, bank=0, policy="opd", macro_step=k, td=td)
        >>> rec(task="T", seed=1, bank=0, policy="opd", macro_step=0, td=td)  # unit 2: skipped
        >>> {k: v.shape for k, v in rec.clips.items()}
        {('T', 0, 0, 'opd'): (3, 4, 8, 3)}
    """

    def __init__(
        self,
        decode: Callable[[torch.Tensor], Any] | None = None,
        *,
        max_units: int = 1,
        plan_key: NestedKey = "video_plan",
        frame_key: NestedKey = ("next", "pixels"),
    ):
        if isinstance(max_units, bool) or not isinstance(max_units, int) or max_units < 1:
            raise ValueError(
                f"EpisodeVideoRecorder max_units must be an int >= 1, got {max_units!r}"
            )
        self.decode = decode
        self.max_units = max_units
        self.plan_key = plan_key
        self.frame_key = frame_key
        self._units: list[tuple] = []
        self._frames: dict[tuple, list[np.ndarray]] = {}

    @property
    def clips(self) -> dict[tuple, np.ndarray]:
        """``(task, seed, bank, policy) -> uint8 [T, H, W', 3]``, in recording order."""
        return {k: np.stack(v) for k, v in self._frames.items()}

    def __call__(self, *, task, seed, bank, policy, macro_step, td: TensorDictBase) -> None:
        unit = (task, int(seed), bank)
        if unit not in self._units:
            if len(self._units) >= self.max_units:
                return
            self._units.append(unit)
        key = (*unit, policy)
        if macro_step == 0:
            self._frames[key] = []  # a unit run again starts its clip again
        real = to_uint8_frames(td.get(self.frame_key))
        real = real.reshape(-1, *real.shape[-3:])[0]  # the one env of the unit
        panels = [real]
        plan = td.get(self.plan_key, None)
        if plan is not None and self.decode is not None:
            z = plan.reshape(-1, *plan.shape[-4:])[:1, -1] if plan.dim() >= 5 else plan[:1]
            with torch.no_grad():
                dec = to_uint8_frames(self.decode(z))[0]
            panels.append(_resize(dec, *real.shape[:2]))
        self._frames.setdefault(key, []).append(np.concatenate(panels, axis=1))

    def save(self, directory: str | Path, *, fps: int = 5, logger: Any = None) -> list[Path]:
        """One mp4 per (unit, policy) in ``directory`` (or ``logger.log_video``); returns paths.

        Files are named ``{task}_seed{seed}_bank{bank}_{policy}.mp4``. With a TorchRL
        ``logger`` each clip is logged as ``video [1, T, 3, H, W]`` under that name
        instead, and the returned list is empty.
        """
        directory = Path(directory)
        paths = []
        for (task, seed, bank, policy), clip in self.clips.items():
            name = f"{task}_seed{seed}_bank{bank}_{policy}".replace("/", "_")
            if logger is not None:
                video = torch.from_numpy(clip).movedim(-1, -3).unsqueeze(0)  # [1, T, 3, H, W]
                logger.log_video(name, video, step=0)
                continue
            paths.append(write_mp4(directory / f"{name}.mp4", clip, fps=fps))
        return paths


def record_videos(
    policies: Mapping[str, Any],
    spec: Any,
    *,
    num_units: int,
    out_dir: str | Path,
    decode: Callable[[torch.Tensor], Any] | None = None,
    fps: int = 5,
    logger: Any = None,
) -> list[Path]:
    """Record every policy on the first ``num_units`` units (plan order) and write the videos.

    Runs :func:`~torchrl_wamopd.evaluation.paired_evaluate` serially on the first units
    of ``spec.seeds x spec.noise_banks`` with an :class:`EpisodeVideoRecorder`. ``spec``
    is the :class:`~torchrl_wamopd.evaluation.PairedSpec` of the evaluation the videos
    illustrate (its task, episode cap, noise role, ...); its backend, cache and progress
    bar are not used.

    Returns:
        The mp4 paths, ``{task}_seed{seed}_bank{bank}_{policy}.mp4`` in ``out_dir``.

    Examples:
        >>> paths = record_videos({"released": pi}, spec, num_units=2, out_dir="videos",
        ...                       decode=codec.decode)  # doctest: +SKIP
    """
    from dataclasses import replace

    from torchrl_wamopd.evaluation.paired import paired_evaluate

    if isinstance(num_units, bool) or not isinstance(num_units, int) or num_units < 1:
        raise ValueError(f"record_videos num_units must be an int >= 1, got {num_units!r}")
    seeds, banks = list(spec.seeds), list(spec.noise_banks)
    # the first units of the plan (seed-major): fewer banks than one seed has, or
    # enough whole seeds
    if num_units < len(banks):
        seeds, banks = seeds[:1], banks[:num_units]
    else:
        seeds = seeds[: -(-num_units // len(banks))]
    recorder = EpisodeVideoRecorder(decode, max_units=num_units)
    serial = replace(spec, seeds=seeds, noise_banks=banks, backend="serial", num_workers=1,
                     cache=None, progress_bar=False, bootstrap_resamples=1)  # fmt: skip
    paired_evaluate(policies, serial, on_step=recorder)
    return recorder.save(out_dir, fps=fps, logger=logger)


def record_model_videos(
    task: str,
    models: Mapping[str, Any],
    codec: Any,
    *,
    seeds: Sequence[int],
    banks: Sequence[Any],
    num_units: int,
    out_dir: str | Path,
    max_macro_steps: int,
    fps: int = 5,
    randomize: Any = None,
) -> list[Path]:
    """:func:`record_videos` for World Action Models in ``make_wam_env`` (``wamopd eval --video``).

    Each model runs as ``WAMPolicy(model)`` in the env ``wamopd eval`` builds, and its
    plans are decoded with ``codec``: the videos are those episodes of the evaluation
    (``randomize``: of its randomised scenes, ``PairedSpec.randomize``).
    """
    from torchrl_wamopd.evaluation.spec import PairedSpec
    from torchrl_wamopd.modules import WAMPolicy
    from torchrl_wamopd.transforms import make_wam_env

    cfg = next(iter(models.values())).config

    def env_fn():
        return make_wam_env(task, codec=codec, config=cfg, max_macro_steps=max_macro_steps)

    def decode(z):
        return codec.decode(z.reshape(-1, *codec.config.latent_shape))

    with torch.no_grad():
        spec = PairedSpec(
            env_fn,
            seeds=seeds,
            noise_banks=banks,
            task=task,
            max_macro_steps=max_macro_steps,
            randomize=randomize,
        )
        return record_videos(
            {name: WAMPolicy(m) for name, m in models.items()},
            spec,
            num_units=num_units,
            out_dir=out_dir,
            decode=decode,
            fps=fps,
        )

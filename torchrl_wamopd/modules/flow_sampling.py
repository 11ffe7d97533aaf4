"""The flow samplers of :class:`~torchrl_wamopd.modules.WorldActionModel`, as plain functions.

Model-free numerics shared by the teacher's and the student's sampler (DESIGN §3):

* :func:`shifted_sigmas`: the Euler grid from sigma = 1 to 0 with the schedule shift.
* :func:`karras_coefficients`: ``(c_skip, c_out)`` of the Karras consistency map.
* :func:`solve_flow`: integrate a flow from noise to sigma = 0, by Euler steps on the
  velocity (``"euler"``) or by consistency jumps to the endpoint (``"consistency"``).

The model passes its own endpoint / velocity closures; nothing here reads a network.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

__all__ = ["karras_coefficients", "shifted_sigmas", "solve_flow"]

#: ``f(x, sigma)`` -> tensor shaped like ``x``; ``sigma`` is ``[N]`` (one per sample)
FlowFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


def shifted_sigmas(num_steps: int, shift: float, *, device=None) -> torch.Tensor:
    """Euler grid ``[num_steps + 1]`` from 1 to 0 with the flow schedule shift.

    ``sigma' = shift * s / (1 + (shift - 1) * s)`` on a uniform grid ``s`` (DESIGN §3:
    shift 5 for video, 1 for action).

    Examples:
        >>> shifted_sigmas(2, 1.0)
        tensor([1.0000, 0.5000, 0.0000])
    """
    if num_steps < 1:
        raise ValueError(f"num_steps must be >= 1, got {num_steps}")
    s = torch.linspace(1.0, 0.0, num_steps + 1, device=device)
    return shift * s / (1.0 + (shift - 1.0) * s)


def karras_coefficients(
    sigma: torch.Tensor, sigma_data: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(c_skip, c_out)`` of the Karras consistency map ``f = c_skip x - c_out v`` at ``sigma``.

    ``c_skip = sd^2 / (sigma^2 + sd^2)``, ``c_out = sigma sd / sqrt(sigma^2 + sd^2)`` with
    ``sd = sigma_data``.

    Examples:
        >>> c_skip, c_out = karras_coefficients(torch.tensor([0.0, 1.0]), 0.5)
        >>> c_skip, c_out
        (tensor([1.0000, 0.2000]), tensor([0.0000, 0.4472]))
    """
    sd2 = sigma_data**2
    c_skip = sd2 / (sigma**2 + sd2)
    c_out = sigma * sigma_data / torch.sqrt(sigma**2 + sd2)
    return c_skip, c_out


def solve_flow(
    noise: torch.Tensor,
    steps: int,
    shift: float,
    endpoint: FlowFn,
    velocity: FlowFn,
    *,
    sampler: str,
) -> torch.Tensor:
    """Integrate a flow from ``noise`` (sigma = 1) to sigma = 0 in ``steps`` steps.

    Consistency sampler (``sampler="consistency"``): jump to the endpoint
    ``endpoint(x, sigma)`` and re-noise with the same ``noise`` at the next sigma
    (linear grid); ``shift`` and ``velocity`` are unused. Flow sampler (any other
    value, ``"euler"``): Euler on ``velocity(x, sigma)`` over the shifted grid
    (:func:`shifted_sigmas`); ``endpoint`` is unused.

    Examples:
        >>> noise = torch.ones(2, 3)
        >>> v = lambda x, s: torch.full_like(x, 2.0)  # v = noise - x0: the flow ends at x0 = -1
        >>> solve_flow(noise, 4, 1.0, None, v, sampler="euler")
        tensor([[-1., -1., -1.],
                [-1., -1., -1.]])
        >>> f = lambda x, s: torch.zeros_like(x)
        >>> solve_flow(noise, 2, 1.0, f, None, sampler="consistency")
        tensor([[0., 0., 0.],
                [0., 0., 0.]])
    """
    n = noise.shape[0]
    x = noise
    if sampler == "consistency":
        sig = torch.linspace(1.0, 0.0, steps + 1, device=noise.device)
        for i in range(steps):
            x0 = endpoint(x, sig[i].expand(n))
            x = (1 - sig[i + 1]) * x0 + sig[i + 1] * noise
        return x0
    sig = shifted_sigmas(steps, shift, device=noise.device)
    for i in range(steps):
        x = x + (sig[i + 1] - sig[i]) * velocity(x, sig[i].expand(n))
    return x

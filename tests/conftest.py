"""Shared test set-up: headless CPU rendering, small thread counts."""

import os

os.environ.setdefault("OMP_NUM_THREADS", "2")

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(2)


@pytest.fixture
def tmp_out(tmp_path):
    """A fresh output folder."""
    return tmp_path / "out"

"""Shared test set-up: headless CPU rendering, small thread counts."""

import os

# Under pytest-xdist (`make test` runs one worker per core) each worker gets one thread:
# two workers x two threads on two cores slowed torch ~10x here (oversubscription).
_THREADS = "1" if os.environ.get("PYTEST_XDIST_WORKER") else "2"
if not os.environ.get("OMP_NUM_THREADS"):
    os.environ["OMP_NUM_THREADS"] = _THREADS

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(int(_THREADS))


@pytest.fixture
def tmp_out(tmp_path):
    """A fresh output folder."""
    return tmp_path / "out"

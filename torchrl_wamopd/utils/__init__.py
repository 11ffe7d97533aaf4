"""Small shared helpers: atomic JSON / folder writes and argument checks.

Examples:
    >>> from torchrl_wamopd.utils import atomic_write_json, check_seed
    >>> check_seed(3, "seed")
    3
"""

from torchrl_wamopd.utils.checks import (
    DEMO_SEEDS,
    HELD_OUT_SEEDS,
    SCREENING_SEEDS,
    SEED_HIGH,
    check_bool,
    check_choice,
    check_float,
    check_int,
    check_seed,
    check_seeds,
    screening_seeds,
)
from torchrl_wamopd.utils.io import atomic_dir, atomic_write_json, read_json

__all__ = [
    "DEMO_SEEDS",
    "HELD_OUT_SEEDS",
    "SCREENING_SEEDS",
    "SEED_HIGH",
    "atomic_dir",
    "atomic_write_json",
    "check_bool",
    "check_choice",
    "check_float",
    "check_int",
    "check_seed",
    "check_seeds",
    "read_json",
    "screening_seeds",
]

"""``python -m torchrl_wamopd.cli``: the ``wamopd`` command."""

from torchrl_wamopd.cli import main

if __name__ == "__main__":
    raise SystemExit(main())

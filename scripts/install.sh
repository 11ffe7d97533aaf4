#!/usr/bin/env bash
# One-shot, idempotent set-up for torchrl_wamopd on a fresh Debian machine.
#
#   * creates .venv (if missing)
#   * installs torch first (CPU wheel torch==2.13.0 by default; override with
#     WAMOPD_TORCH_SPEC, e.g. WAMOPD_TORCH_SPEC="torch==2.13.0" plus
#     WAMOPD_TORCH_INDEX=<your CUDA index url>), so the project's own torch
#     range never pulls a multi-GB CUDA build on a CPU machine
#   * installs the package in editable mode with the dev and ray extras
#     (WAMOPD_EXTRAS, default "dev,ray"; the ray extra adds ~30-50 s and ~250 MB,
#     set WAMOPD_EXTRAS=dev to skip it: the Ray tests are then skipped)
#   * makes sure SAPIEN sees a Vulkan device; if not, installs Mesa's lavapipe
#     >= 24.3 (Debian 12: bookworm-backports, Debian 13: main) and checks again.
#
# A second run only verifies and takes seconds.
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=${VENV:-.venv}
PY=${PYTHON:-python3}
TORCH_SPEC=${WAMOPD_TORCH_SPEC:-torch==2.13.0}
EXTRAS=${WAMOPD_EXTRAS:-dev,ray}
STAMP="$VENV/.wamopd-installed"

say() { printf '[install] %s\n' "$*"; }
die() { printf '[install] ERROR: %s\n' "$*" >&2; exit 1; }

if [ ! -x "$VENV/bin/python" ]; then
  say "creating virtual environment $VENV"
  "$PY" -m venv "$VENV"
  "$VENV/bin/pip" install -q --upgrade pip
fi
VPY="$VENV/bin/python"

if ! "$VPY" -c "import torch" >/dev/null 2>&1; then
  say "installing $TORCH_SPEC first (CPU wheel unless WAMOPD_TORCH_SPEC/WAMOPD_TORCH_INDEX say otherwise)"
  if [ -n "${WAMOPD_TORCH_INDEX:-}" ]; then
    "$VENV/bin/pip" install "$TORCH_SPEC" --index-url "$WAMOPD_TORCH_INDEX"
  else
    "$VENV/bin/pip" install "$TORCH_SPEC"
  fi
fi

# Re-install the package only when pyproject.toml or the extras changed since the last run.
if [ ! -f "$STAMP" ] || [ pyproject.toml -nt "$STAMP" ] || [ "$(cat "$STAMP")" != "$EXTRAS" ]; then
  say "installing torchrl_wamopd (editable, extras: $EXTRAS)"
  "$VENV/bin/pip" install -e ".[$EXTRAS]"
  printf '%s' "$EXTRAS" > "$STAMP"
else
  say "package already installed (pyproject.toml unchanged)"
fi

vulkan_ok() { "$VPY" scripts/check_vulkan.py >/dev/null 2>&1; }

if vulkan_ok; then
  say "SAPIEN sees a Vulkan device"
  exit 0
fi

say "SAPIEN finds no Vulkan device: installing Mesa lavapipe (CPU Vulkan) >= 24.3"
if ! command -v apt-get >/dev/null 2>&1 || [ "$(id -u)" != 0 ]; then
  die "no apt-get or not root. Install by hand: Mesa's Vulkan drivers >= 24.3 (lavapipe)
  Debian 12: add 'deb http://deb.debian.org/debian bookworm-backports main' to your apt sources, then
             apt-get install -t bookworm-backports mesa-vulkan-drivers libvulkan1
  Debian 13 / Ubuntu 24.10+: apt-get install mesa-vulkan-drivers libvulkan1
  then rerun 'make install'."
fi
codename=$(. /etc/os-release && echo "${VERSION_CODENAME:-}")
export DEBIAN_FRONTEND=noninteractive
if [ "$codename" = "bookworm" ]; then
  if ! grep -rqs "bookworm-backports" /etc/apt/sources.list /etc/apt/sources.list.d/; then
    say "adding bookworm-backports to /etc/apt/sources.list.d/wamopd-backports.list"
    echo "deb http://deb.debian.org/debian bookworm-backports main" > /etc/apt/sources.list.d/wamopd-backports.list
  fi
  apt-get update -q
  apt-get install -y -q -t bookworm-backports mesa-vulkan-drivers libvulkan1
else
  apt-get update -q
  apt-get install -y -q mesa-vulkan-drivers libvulkan1
fi
say "installed: $(dpkg-query -W -f='${Package} ${Version}' mesa-vulkan-drivers)"

if ! vulkan_ok; then
  "$VPY" scripts/check_vulkan.py || true
  die "SAPIEN still sees no Vulkan device after installing lavapipe (see above). Mesa >= 24.3 is required."
fi
say "SAPIEN sees a Vulkan device"

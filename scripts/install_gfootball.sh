#!/usr/bin/env bash
# Install Google Research Football (gfootball 2.10.2, a C++ engine built from its sdist) into
# the ACTIVE Python virtual environment, for the grf_3v2 preset (envs/grf_adapter.py).
#
#   . .venv/bin/activate && bash scripts/install_gfootball.sh
#
# Not part of the default install or of CI: everything that needs the engine skips without it.
# Idempotent: does nothing when `python -c "import gfootball"` already works.
# Steps (times and sizes measured: docs/envs/soccer.md, "Real Google Research Football"):
#   1. Debian packages the engine links against (SDL2, Boost.Python; apt-get, as root);
#   2. the Python packages the build script and the package import (psutil, six, gym 0.25.2,
#      wheel, setuptools, absl-py, scipy, OpenCV), without replacing a pygame that is already
#      importable (pygame-ce provides the module `pygame` under another distribution name);
#   3. `pip install --no-build-isolation --no-deps gfootball==2.10.2`: the build runs `python`
#      and `python3` from PATH, which is why the venv must be active.
# Environment: GFOOTBALL_VERSION (default 2.10.2), SKIP_APT=1 to skip step 1.
set -euo pipefail

GFOOTBALL_VERSION="${GFOOTBALL_VERSION:-2.10.2}"

if [[ -z "${VIRTUAL_ENV:-}" ]]; then
    echo "install_gfootball.sh: no virtual environment is active; run '. .venv/bin/activate' first" \
         "(the gfootball build calls 'python' from PATH and must find the venv's packages)" >&2
    exit 2
fi
if [[ "$(command -v python)" != "$VIRTUAL_ENV/bin/python" ]]; then
    echo "install_gfootball.sh: 'python' on PATH is $(command -v python), not $VIRTUAL_ENV/bin/python;" \
         "activate the venv in this shell" >&2
    exit 2
fi
if python -c "import gfootball" 2>/dev/null; then
    echo "gfootball is already importable in $VIRTUAL_ENV: nothing to do"
    exit 0
fi

start=$(date +%s)
APT_PACKAGES=(libsdl2-dev libsdl2-image-dev libsdl2-ttf-dev libsdl2-gfx-dev
              libboost-thread-dev libboost-system-dev libboost-filesystem-dev libboost-python-dev
              cmake g++ make)
if [[ "${SKIP_APT:-0}" != "1" ]]; then
    missing=()
    for p in "${APT_PACKAGES[@]}"; do
        dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
    done
    if (( ${#missing[@]} )); then
        if [[ "$(id -u)" != "0" ]]; then
            echo "install_gfootball.sh: missing Debian packages: ${missing[*]}; install them as root" \
                 "(apt-get update && apt-get install -y ${missing[*]}) or rerun with SKIP_APT=1" >&2
            exit 2
        fi
        echo "== apt-get install ${missing[*]}"
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}"
    fi
fi

echo "== Python packages for the build and the import"
pip install -q psutil six "gym==0.25.2" wheel setuptools absl-py scipy
python -c "import cv2" 2>/dev/null || pip install -q opencv-python-headless
python -c "import pygame" 2>/dev/null || pip install -q "pygame>=2.1"

echo "== pip install gfootball==$GFOOTBALL_VERSION (builds the C++ engine, several minutes)"
pip install --no-build-isolation --no-deps "gfootball==$GFOOTBALL_VERSION"

python -c "import gfootball.env as e; env = e.create_environment('academy_3_vs_1_with_keeper', representation='raw', number_of_left_players_agent_controls=3); env.reset(); env.step([0, 0, 0]); env.close(); print('gfootball works')"
end=$(date +%s)
site=$(python -c "import os, gfootball; print(os.path.dirname(os.path.dirname(gfootball.__file__)))")
echo "installed in $((end - start)) s; size: $(du -sh "$site/gfootball" "$site/gfootball_engine" 2>/dev/null | awk '{print $1, $2}' | tr '\n' ' ')"

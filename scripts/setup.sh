#!/usr/bin/env bash
# One setup step: creates (or brings up to date) the two virtual environments under build/.
#   build/venv-backend  torch, Open3D, ... and the native module; runs `python -m backend`
#   build/venv-blender  bpy from PyPI (needs numpy<2), standing in for Blender's own Python
# Idempotent: each environment records a hash of what it was built from and is left alone
# when nothing changed, so a second run takes about a second.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
BUILD="$ROOT/build"
PYTHON="${FIRE3D_PYTHON:-python3.11}"
mkdir -p "$BUILD"

if ! command -v "$PYTHON" >/dev/null 2>&1; then
    echo "setup: $PYTHON not found. Install Python 3.11 or set FIRE3D_PYTHON to its path." >&2
    exit 1
fi

hash_of() { cat "$@" | sha256sum | cut -d' ' -f1; }

# make_env NAME STAMP_INPUTS... : create build/venv-NAME and install requirements/NAME.txt
make_env() {
    local name="$1"; shift
    local venv="$BUILD/venv-$name"
    local req="$ROOT/requirements/$name.txt"
    local want; want="$(hash_of "$req" "$@")"
    if [[ -f "$venv/.fire3d-stamp" && "$(cat "$venv/.fire3d-stamp")" == "$want" ]]; then
        echo "setup: $name environment up to date ($venv)"
        return 0
    fi
    echo "setup: installing the $name environment into $venv ..."
    [[ -x "$venv/bin/python" ]] || "$PYTHON" -m venv "$venv"
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check --upgrade pip
    "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r "$req"
    echo "$want" > "$venv/.fire3d-stamp"
}

make_env backend "$ROOT/requirements/dev.txt"
"$BUILD/venv-backend/bin/python" -m pip install --quiet --disable-pip-version-check -r "$ROOT/requirements/dev.txt"

# The native module is rebuilt only when its sources or FIRE3D_CUDA change. FIRE3D_CUDA=OFF: CPU
# kernels only; AUTO: also the CUDA kernels when nvcc works; ON: require them (they take minutes
# to compile). Default: AUTO where a GPU is visible (the only place they can run), else OFF.
if [[ -z "${FIRE3D_CUDA:-}" ]]; then
    if command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi -L >/dev/null 2>&1; then
        FIRE3D_CUDA=AUTO
    else
        FIRE3D_CUDA=OFF
    fi
fi
export FIRE3D_CUDA
native_hash="$( (echo "FIRE3D_CUDA=$FIRE3D_CUDA"; find "$ROOT/native" -type f \( -name '*.cpp' -o -name '*.h' -o -name '*.cu' -o -name '*.txt' -o -name '*.toml' -o -name '*.py' \) -not -path '*/build/*' | sort | xargs cat) | sha256sum | cut -d' ' -f1)"
native_stamp="$BUILD/venv-backend/.fire3d-native-stamp"
if [[ -f "$ROOT/native/pyproject.toml" ]]; then
    if [[ ! -f "$native_stamp" || "$(cat "$native_stamp")" != "$native_hash" ]]; then
        echo "setup: building the native module (C++/OpenMP; CUDA kernels: FIRE3D_CUDA=$FIRE3D_CUDA) ..."
        "$BUILD/venv-backend/bin/python" -m pip install --quiet --disable-pip-version-check \
            --no-build-isolation --config-settings=build-dir="$BUILD/native" "$ROOT/native"
        echo "$native_hash" > "$native_stamp"
    else
        echo "setup: native module up to date"
    fi
fi

make_env blender

mkdir -p "$BUILD/blender-user"
echo "setup: done. Backend: $BUILD/venv-backend/bin/python  Blender stand-in: $BUILD/venv-blender/bin/python"

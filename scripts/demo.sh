#!/usr/bin/env bash
# First command for a newcomer: set up what is missing, generate a benchmark room (no binary
# data is committed), reconstruct it into out/demo/ and write a preview image.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
scripts/setup.sh
PY=build/venv-backend/bin/python
if [[ ! -f out/demo-capture/capture.json ]]; then
    echo "demo: generating a benchmark room (cluttered tier, seed 1) into out/demo-capture ..."
    "$PY" -m backend.eval.synth --tier cluttered --seed 1 -o out/demo-capture
fi
"$PY" -m backend reconstruct out/demo-capture -o out/demo --preview out/demo/preview.png "$@"
echo "demo: scene folder: $ROOT/out/demo (open it in Blender with FIRE3D > Import Scene)"
echo "demo: preview image: $ROOT/out/demo/preview.png"

#!/usr/bin/env bash
# The whole suite: ruff, the backend tests in the backend environment, then the Blender-side
# tests in the bpy environment. Runs setup first (quick when nothing changed).
# Extra arguments go to both pytest runs, e.g. scripts/test.sh -k capture
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
"$ROOT/scripts/setup.sh"

# Blender writes its config and extensions here, never into the home directory.
export BLENDER_USER_RESOURCES="$ROOT/build/blender-user"

echo "== ruff"
build/venv-backend/bin/ruff check .

echo "== backend tests"
build/venv-backend/bin/python -m pytest tests --ignore=tests/blender "$@"

echo "== Blender tests"
status=0
build/venv-blender/bin/python -m pytest tests/blender "$@" || status=$?
# pytest exits 5 when a -k filter selects nothing here; that is not a failure of the suite.
if [[ $status -ne 0 && $status -ne 5 ]]; then exit $status; fi

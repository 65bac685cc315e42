"""Build and validate the extension zip with Blender's own extension CLI.

    build/venv-blender/bin/python scripts/build_extension.py [--output-dir build]

Uses ``blender_ext.py`` from the pip ``bpy`` wheel (no Blender binary needed); writes
``build/fire3d-<version>.zip`` and validates it. Prints the zip's path.
"""

import argparse
import importlib.util
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def blender_ext_cli() -> Path:
    spec = importlib.util.find_spec("bpy")  # the wheel's folder, without importing Blender
    folders = spec.submodule_search_locations if spec else []
    pattern = "*/scripts/addons_core/bl_pkg/cli/blender_ext.py"
    candidates = sorted(path for folder in folders for path in Path(folder).glob(pattern))
    if not candidates:
        raise SystemExit("blender_ext.py not found in the bpy wheel; run scripts/setup.sh")
    return candidates[-1]


def build(output_dir: Path) -> Path:
    manifest = tomllib.loads((ROOT / "blender_manifest.toml").read_text())
    output_dir.mkdir(parents=True, exist_ok=True)
    zip_path = output_dir / f"{manifest['id']}-{manifest['version']}.zip"
    cli = blender_ext_cli()
    subprocess.run([sys.executable, str(cli), "build", "--source-dir", str(ROOT),
                    "--output-filepath", str(zip_path)], check=True)
    subprocess.run([sys.executable, str(cli), "validate", str(zip_path)], check=True)
    return zip_path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--output-dir", type=Path, default=ROOT / "build")
    args = parser.parse_args()
    print(build(args.output_dir.absolute()))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""``python -m backend export usd SCENE_DIR [-o scene.usdc] [--usdz]``: a scene folder in another format.

The stage is written beside a temporary name and renamed into place when complete, its
``textures/`` folder first, so a stage never names textures that are not there; an existing
stage or textures folder is replaced only with ``--overwrite``.
"""

import argparse
import os
import shutil
import tempfile
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    formats = p.add_subparsers(dest="format", required=True, metavar="FORMAT")
    usd = formats.add_parser("usd", help="one USD stage with UsdPreviewSurface materials and UsdPhysics rigid bodies",
                             description="Write a scene folder as one USD stage (+Z up, metres) with "
                                         "UsdPreviewSurface materials and UsdPhysics rigid bodies.")
    usd.add_argument("scene", help="scene folder (holding scene.json)")
    usd.add_argument("-o", "--output",
                     help="stage to write (.usdc, .usda, .usd or .usdz); default SCENE/scene.usdc "
                          "(SCENE/scene.usdz with --usdz). Textures go to textures/ beside it")
    usd.add_argument("--usdz", action="store_true", help="one packed .usdz file, textures inside")
    usd.add_argument("--overwrite", action="store_true", help="replace an existing stage and its textures/ folder")


def _target(args: argparse.Namespace) -> Path:
    from backend.errors import Fire3DError
    from backend.export.usd import STAGE_SUFFIXES, TEXTURE_SUFFIXES

    scene = Path(args.scene)
    if not (scene / "scene.json").is_file():
        raise Fire3DError(f"{scene} is not a scene folder (it has no scene.json): give the folder "
                          "`python -m backend reconstruct` wrote.")
    target = Path(args.output) if args.output else scene / ("scene.usdz" if args.usdz else "scene.usdc")
    if target.suffix not in STAGE_SUFFIXES:
        raise Fire3DError(f"{target}: a USD stage's name ends in {', '.join(STAGE_SUFFIXES)}; e.g. -o scene.usdc, "
                          "or scene.usdz for one packed file.", code="bad_output")
    if args.usdz and target.suffix != ".usdz":
        raise Fire3DError(f"--usdz writes one packed file: name it {target.with_suffix('.usdz')}, not {target}.",
                          code="bad_output")
    if target.is_dir():
        raise Fire3DError(f"{target} is a folder: give a file name for the stage, e.g. {target / 'scene.usdc'}.",
                          code="bad_output")
    existing = [target] if target.exists() else []
    textures = target.parent / "textures"
    if target.suffix != ".usdz" and textures.exists():
        foreign = ([p.name for p in textures.iterdir() if not p.name.endswith(TEXTURE_SUFFIXES)]
                   if textures.is_dir() else [textures.name])
        if foreign:
            raise Fire3DError(f"{textures} holds files FIRE3D did not write (e.g. {foreign[0]}): move them away, "
                              "or write the stage into another folder with -o.", code="bad_output")
        existing.append(textures)
    if existing and not args.overwrite:
        raise Fire3DError(f"{existing[0]} already exists: pass --overwrite to replace it, or give another -o.",
                          code="bad_output")
    return target


def run(args: argparse.Namespace) -> int:
    from backend.errors import Fire3DError
    from backend.export.usd import write_usd

    target = _target(args)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        work = Path(tempfile.mkdtemp(prefix=f".{target.name}.partial-", dir=target.parent))
    except OSError as exc:
        raise Fire3DError(f"cannot write beside {target} ({exc.strerror}): give a folder you can write to.",
                          code="bad_output") from None
    try:
        write_usd(args.scene, work / target.name)
        textures = target.parent / "textures"
        if (work / "textures").is_dir():
            if textures.exists():
                shutil.rmtree(textures)  # checked by _target: --overwrite was given
            os.replace(work / "textures", textures)
        os.replace(work / target.name, target)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    print(f"wrote {target}")
    return 0

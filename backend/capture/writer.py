"""Write a :class:`Capture` as a capture v1 folder (DESIGN.md) into the folder it is given.

The caller owns atomicity: ``python -m backend capture`` passes the temporary folder of
:func:`backend.output.output_folder`.
"""

import json
import os
import shutil
from pathlib import Path

import numpy as np

from backend.capture import image_io
from backend.capture.types import Capture
from backend.errors import Fire3DError


def _png_depth_scale(capture: Capture) -> float:
    """The capture's own depth scale (so its depth round-trips exactly), unless the farthest depth would
    overflow 16 bits at that scale: then millimetres (up to 65 m)."""
    farthest = max((float(np.nanmax(f.depth)) for f in capture.frames if f.depth is not None and f.depth.size),
                   default=0.0)
    scale = float(capture.depth_scale)
    return scale if farthest * scale <= 65535 else 1000.0


def write_capture(capture: Capture, out_dir: str | Path, copy_gt: bool = True) -> Path:
    """Write ``capture`` into ``out_dir`` (absent or empty); return the folder."""
    out_dir = Path(out_dir)
    depth_scale = _png_depth_scale(capture)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "rgb").mkdir()
    if capture.has_depth:
        (out_dir / "depth").mkdir()
    frames = []
    for i, frame in enumerate(capture.frames):
        entry = {"rgb": f"rgb/{i:06d}.png", "width": frame.width, "height": frame.height}
        image_io.write_rgb(out_dir / entry["rgb"], frame.rgb)
        if frame.depth is not None:
            entry["depth"] = f"depth/{i:06d}.png"
            image_io.write_depth_png(out_dir / entry["depth"], frame.depth, depth_scale)
        if frame.K is not None:
            entry["K"] = np.asarray(frame.K).tolist()
        if frame.T_world_cam is not None:
            entry["T_world_cam"] = np.asarray(frame.T_world_cam).tolist()
        if frame.timestamp is not None:
            entry["timestamp"] = frame.timestamp
        if frame.source is not None:
            entry["source"] = frame.source
        frames.append(entry)
    meta = {
        "format": "fire3d-capture",
        "version": 1,
        "units": "meters",
        "up": None if capture.up is None else np.asarray(capture.up, dtype=float).tolist(),
        "depth_scale": depth_scale,
        "source": {"path": capture.source, "format": capture.source_format},
        "leveling_rotation": np.asarray(capture.leveling_rotation, dtype=float).tolist(),
        "leveling_translation": np.asarray(capture.leveling_translation, dtype=float).tolist(),
        "frames": frames,
    }
    if capture.estimated is not None:
        meta["estimated"] = capture.estimated
    (out_dir / "capture.json").write_text(json.dumps(meta, indent=1))
    if copy_gt and capture.gt_dir is not None and Path(capture.gt_dir).is_dir():
        copy_ground_truth(Path(capture.gt_dir), out_dir / "gt")
    return out_dir


def copy_ground_truth(src: Path, dst: Path) -> None:
    """Copy ``src`` (a capture's ``gt/``) to ``dst`` without following symbolic links out of the capture.

    A symbolic link to a file inside the capture is copied as that file; a link out of it, a link
    to a folder, a broken link or a link loop is refused, so nothing outside the capture is ever
    read into the output.
    """
    capture = src.parent.resolve()
    for folder, dirs, files in os.walk(src, followlinks=False):
        here = Path(folder)
        (dst / here.relative_to(src)).mkdir(parents=True, exist_ok=True)
        for name in dirs:
            if (here / name).is_symlink():
                raise Fire3DError(f"{here / name} is a symbolic link to a folder: replace it with the folder itself "
                                  "(ground truth is copied without following links).")
        for name in files:
            path = here / name
            real = path
            if path.is_symlink():
                try:
                    real = path.resolve(strict=True)
                except (OSError, RuntimeError):
                    raise Fire3DError(f"{path} is a broken symbolic link or a link loop: replace it with the file "
                                      "it stands for.") from None
                if capture not in real.parents:
                    raise Fire3DError(f"{path} is a symbolic link to {real}, outside the capture: copy that file "
                                      "into the capture instead; nothing outside it is copied.")
            if real.is_file():
                shutil.copyfile(real, dst / path.relative_to(src))

"""The one owner of atomic output: where a command or job may write, and the temporary folder it fills.

Only the outermost entry (a CLI command, a server job, a benchmark run) opens
:func:`output_folder`; stages write plainly into the folder they are given. The rule, the same for
the CLI, the server and the Blender client:

- the target may be a folder that does not exist, an empty folder, or — with ``overwrite`` — a
  previous FIRE3D output of the same kind holding nothing but what FIRE3D writes;
- never a file, the input itself or a folder holding the input, the current directory, the home
  directory, or a folder holding either;
- everything is written into a temporary sibling (``.NAME.partial-*``) that is renamed into place
  only when complete; a failure, a cancel, Ctrl-C, SIGTERM or SIGHUP removes it, and a replaced
  previous output is removed only once the new one is in place.
"""

import os
import shutil
import tempfile
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from backend.errors import Fire3DError


@dataclass(frozen=True)
class OutputKind:
    """What a folder of one kind holds: its marker file and every top-level name FIRE3D writes there."""

    marker: str
    names: frozenset[str]
    what: str


KINDS = {
    "scene": OutputKind("scene.json", frozenset({
        "scene.json", "objects", "scene.glb", "scene.usdc", "scene.usdz", "textures", "preview.png",
        "instances.npz", "topdown.png", "capture_check.json", "capture_check.png"}), "scene folder"),
    "capture": OutputKind("capture.json", frozenset({
        "capture.json", "rgb", "depth", "gt", "capture_check.json", "capture_check.png"}), "capture folder"),
    "check": OutputKind("capture_check.json", frozenset({"capture_check.json", "capture_check.png"}),
                        "capture check folder"),
}
"""Output kinds by name. A stage that writes a new top-level file adds its name here."""


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


_UMASK = _umask()  # read once: os.umask is process-wide and not thread-safe to query later


def _resolved(path: str | os.PathLike) -> Path:
    return Path(os.path.expanduser(os.fspath(path))).absolute().resolve()


def _is_within(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def check_output_target(target: str | os.PathLike, kind: str, overwrite: bool = False,
                        inputs: Iterable[str | os.PathLike] = ()) -> Path:
    """The resolved target when it may be written, else a Fire3DError saying what is there and what to do."""
    spec = KINDS[kind]
    raw = Path(os.path.expanduser(os.fspath(target)))
    path = _resolved(target)
    protected = {"the current directory": _resolved(Path.cwd()), "your home directory": _resolved(Path.home())}
    for name, folder in protected.items():
        if _is_within(folder, path):
            where = "is" if folder == path else "holds"
            raise Fire3DError(f"{raw} {where} {name}: refusing to write a {spec.what} there. "
                              f"Give a new folder, e.g. -o {raw / 'fire3d_out'}.", code="bad_output")
    for source in inputs:
        source = _resolved(source)
        if _is_within(source, path):
            where = "is the input" if source == path else f"holds the input {source}"
            raise Fire3DError(f"{raw} {where}: writing there would replace it. Give a new folder for the output.",
                              code="bad_output")
    if raw.is_symlink() and not raw.exists():
        raise Fire3DError(f"{raw} is a broken symbolic link: give a real folder for the output.", code="bad_output")
    if not path.exists():
        return path
    if not path.is_dir():
        raise Fire3DError(f"{raw} is a file, not a folder: give a new folder for the {spec.what}.", code="bad_output")
    try:
        entries = sorted(p.name for p in path.iterdir())
    except OSError as exc:
        raise Fire3DError(f"{raw} cannot be read ({exc.strerror}): give a folder you can write to.",
                          code="bad_output") from None
    if not entries:
        return path
    foreign = [n for n in entries if n not in spec.names]
    shown = ", ".join(foreign[:4]) + (f" and {len(foreign) - 4} more" if len(foreign) > 4 else "")
    if spec.marker not in entries:
        count = f"{len(entries)} entr{'y' if len(entries) == 1 else 'ies'}"
        raise Fire3DError(f"{raw} is not empty ({count}, e.g. {shown or entries[0]}) and is not a "
                          f"FIRE3D {spec.what}: nothing was written. Give a new or empty folder.", code="bad_output")
    if not overwrite:
        raise Fire3DError(f"{raw} already holds a FIRE3D {spec.what} ({spec.marker}): pass --overwrite to replace "
                          "it, or give a new folder.", code="bad_output")
    if foreign:
        raise Fire3DError(f"{raw} holds a FIRE3D {spec.what} but also {shown}, which FIRE3D did not write: "
                          "move those away first, or give a new folder. Nothing was replaced.", code="bad_output")
    return path


@contextmanager
def output_folder(target: str | os.PathLike, kind: str, *, overwrite: bool = False,
                  inputs: Iterable[str | os.PathLike] = (), token=None) -> Iterator[Path]:
    """Check ``target`` (see the module docstring) and yield an empty temporary sibling to fill.

    On success the sibling is renamed to ``target`` (replacing an empty folder or, with
    ``overwrite``, a previous output); on any exception, KeyboardInterrupt included, it is removed.
    ``token`` (a :class:`backend.job.CancelToken`) is checked once more before the rename: a cancel that
    came in during the last write, or a Ctrl-C a library swallowed (see ``stop_on_signals``), still
    leaves nothing behind.
    """
    path = check_output_target(target, kind, overwrite, inputs)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.partial-", dir=path.parent))
    except OSError as exc:
        raise Fire3DError(f"cannot create the output folder {path} ({exc.strerror}): give a folder you can "
                          "write to.", code="bad_output") from None
    try:
        os.chmod(tmp, 0o777 & ~_UMASK)  # mkdtemp makes it private; outputs get normal permissions
        yield tmp
        if token is not None:
            token.check()
        if not (tmp / KINDS[kind].marker).is_file():
            raise RuntimeError(f"the {KINDS[kind].what} was not completed ({KINDS[kind].marker} is missing)")
        _move_into_place(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _move_into_place(tmp: Path, path: Path) -> None:
    if not path.exists():
        os.replace(tmp, path)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{path.name}.old-", dir=path.parent))
    os.replace(path, old / path.name)
    try:
        os.replace(tmp, path)
    except BaseException:
        os.replace(old / path.name, path)  # put the previous output back
        old.rmdir()
        raise
    shutil.rmtree(old, ignore_errors=True)

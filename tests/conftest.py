"""Shared fixtures. Kept free of heavy imports: it is loaded in both environments."""

import os
import signal
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
SHARED_DATA = Path(os.environ.get("FIRE3D_SHARED_DATA", REPO.parent / "shared" / "data"))

# The core suite makes its own data: generated rooms use only our own shapes, never the shared meshes, so
# they are the same rooms on every machine (backend.eval.synth.scene.OWN_SHAPES_ENV; set here, before
# any backend import, so the backend processes the tests start inherit it). Tests of the shared data
# take the ``shared_data`` fixture and pass its paths explicitly.
os.environ["FIRE3D_SYNTH_OWN_SHAPES"] = "1"


@pytest.fixture(scope="session")
def repo_root() -> Path:
    return REPO


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """The research-licensed development data; tests using it skip when it is absent."""
    if not SHARED_DATA.is_dir() or not any(SHARED_DATA.iterdir()):
        pytest.skip(f"development data not found at {SHARED_DATA}")
    return SHARED_DATA


GT_SMALL = {"perception": {"engine": "ground_truth"}, "texture_size": 512, "max_frames": 0}
"""Reconstruction settings of the small scene below: ground-truth perception, every frame, small textures."""


@pytest.fixture(scope="session")
def small_capture(tmp_path_factory) -> Path:
    """A small sparse benchmark room with ground truth: 4 objects, 24 frames of 160×120."""
    from backend.eval.synth import generate_scene

    return generate_scene("sparse", 9, tmp_path_factory.mktemp("cap") / "sparse9", width=160, height=120,
                          n_frames=24, n_objects=4)


@pytest.fixture(scope="session")
def scene_dir(small_capture, tmp_path_factory) -> Path:
    """``small_capture`` reconstructed with ground-truth perception (read, never changed, by the tests using it)."""
    from backend.config import load_config
    from backend.pipeline import run_reconstruction

    out = tmp_path_factory.mktemp("scene") / "scene"
    run_reconstruction(small_capture, out, load_config(GT_SMALL))
    return out


def decomposing_processes() -> list[int]:
    """Process ids of this test process's V-HACD children alive now (``backend.export.vhacd_child``;
    Linux's /proc), not another suite's running beside it."""
    found = []
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            parent = int((cmdline.parent / "stat").read_text().rsplit(")", 1)[1].split()[1])
            if parent == os.getpid() and b"backend.export.vhacd_child" in cmdline.read_bytes():
                found.append(int(cmdline.parent.name))
        except (OSError, IndexError, ValueError):  # ended while we looked
            pass
    return found


STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def terminal_signals() -> None:
    """``preexec_fn`` for a child the test signals: the stop signals as a terminal leaves them, even when the
    suite itself runs under ``nohup … &`` (which ignores SIGHUP and SIGINT, and children inherit that)."""
    for signum in STOP_SIGNALS:
        signal.signal(signum, signal.SIG_DFL)


@pytest.fixture(autouse=True)
def ctrl_c_handled():
    """Python's own Ctrl-C handler in this process, as from a terminal: a suite started in the background
    (``nohup … &``) inherits SIGINT ignored, and the in-process Ctrl-C tests would then send it to nobody."""
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        yield
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    else:
        yield


def swallowing_a_ctrl_c(function):
    """``function`` as a library that catches BaseException around its work makes it: a Ctrl-C while it
    runs is lost (trimesh does this around its imports)."""
    def wrapped(*args, **kwargs):
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.5)
        except BaseException:  # noqa: BLE001, S110
            pass
        return function(*args, **kwargs)
    return wrapped

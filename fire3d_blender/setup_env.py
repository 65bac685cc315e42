"""Create the backend environment beside the extension (bpy-free): "Set up backend".

The steps are those of ``scripts/setup.sh`` for the backend alone: a virtual environment at
``build/venv-backend``, ``pip install -r requirements/backend.txt``, then the native module.
They run one after another in a worker thread; ``status`` is read by a timer for the
progress readout. pip downloads the packages, so this step needs a network connection
(the extension itself opens none).
"""

import os
import shutil
import subprocess
import sys
import threading
from dataclasses import dataclass
from pathlib import Path

from .backend_client import EXTENSION_DIR, venv_python


@dataclass
class SetupStatus:
    running: bool = False
    fraction: float = 0.0
    message: str = ""
    failed: bool = False


def base_python() -> str:
    """Interpreter that creates the venv: $FIRE3D_PYTHON, python3.11 on PATH, else this one."""
    return os.environ.get("FIRE3D_PYTHON") or shutil.which("python3.11") or sys.executable


def setup_steps(extension_dir: Path = EXTENSION_DIR) -> list[tuple[str, list[str]]]:
    requirements = extension_dir / "requirements" / "backend.txt"
    if not requirements.is_file():
        raise FileNotFoundError(
            f"{requirements} is missing from this copy of the extension; reinstall the FIRE3D zip, "
            "or create a backend environment yourself and choose its Python in the preferences"
        )
    venv = extension_dir / "build" / "venv-backend"
    python = str(venv_python(venv))
    pip = [python, "-m", "pip", "install", "--disable-pip-version-check", "--progress-bar", "off"]
    steps = [
        ("creating the environment", [base_python(), "-m", "venv", str(venv)]),
        ("updating pip", [*pip, "--upgrade", "pip"]),
        ("installing the backend packages", [*pip, "-r", str(requirements)]),
    ]
    if (extension_dir / "native" / "pyproject.toml").is_file():
        steps.append(("building the native module", [*pip, "--no-build-isolation", str(extension_dir / "native")]))
    return steps


def run_setup(status: SetupStatus, extension_dir: Path = EXTENSION_DIR) -> threading.Thread:
    """Start the steps in a thread that keeps ``status`` current; returns the thread."""
    steps = setup_steps(extension_dir)
    status.running, status.failed, status.fraction, status.message = True, False, 0.0, "starting"

    def work():
        try:
            for index, (title, command) in enumerate(steps):
                status.fraction, status.message = index / len(steps), title
                process = subprocess.Popen(
                    command, cwd=extension_dir, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
                )
                last = ""
                for line in process.stdout:
                    if line.strip():
                        last = line.strip()
                        status.message = f"{title}: {last[:120]}"
                if process.wait() != 0:
                    status.failed = True
                    status.message = f"Set up backend failed while {title}: {last}"
                    return
            status.fraction, status.message = 1.0, f"backend ready: {venv_python(extension_dir / 'build/venv-backend')}"
        except OSError as exc:
            status.failed, status.message = True, f"Set up backend could not run: {exc}"
        finally:
            status.running = False

    thread = threading.Thread(target=work, name="fire3d-setup", daemon=True)
    thread.start()
    return thread

"""A reconstruction seen from Blender: backend events turned into imported objects.

``SceneJob.step`` is the one place events are handled; the modal operator calls it from its
timer (Blender stays responsive) and background mode calls it in a blocking loop. All
Blender data is written here, on the main thread. A job that fails or is cancelled removes
what it imported, so the user's scene is as it was before.
"""

import re
import time
from datetime import datetime
from pathlib import Path

import bpy

from . import backend_client, camera_track, importer, preferences
from .properties import movie_clip_input
from .scene_format import SceneFormatError, parse_object, read_scene

_backend: backend_client.BackendProcess | None = None
_active: "SceneJob | None" = None


def backend(python: str) -> backend_client.BackendProcess:
    """The running backend for ``python``, started on first use and kept for later jobs."""
    global _backend
    if not python:
        raise backend_client.BackendError(
            "no backend environment is configured: press Set up backend in the FIRE3D preferences, "
            "or choose a backend Python there"
        )
    if _backend is None or _backend.python != python or not _backend.running:
        if _backend is not None:
            _backend.kill()
        _backend = backend_client.BackendProcess(python)
    _backend.start()
    return _backend


def stop_backend() -> None:
    """Stop the backend; a running job is cancelled and what it imported removed."""
    global _backend
    job = active_job()
    if job is not None:
        job.cancel()
    if _backend is not None:
        _backend.stop()
        _backend = None
    while job is not None and not job.step(timeout_s=0.5):
        pass  # the process has exited: its exit event ends the job


def active_job() -> "SceneJob | None":
    return _active if _active is not None and not _active.finished else None


def job_folder_for(clip: str, root: str) -> Path:
    stem = re.sub(r"[^A-Za-z0-9_.-]+", "_", Path(clip.rstrip("/\\")).stem) or "clip"
    return Path(root) / f"{stem}_{datetime.now():%Y%m%d-%H%M%S-%f}"


class SceneJob:
    def __init__(self, scene: bpy.types.Scene, clip: str, settings: preferences.Settings | None = None):
        self.scene = scene
        self.clip = clip
        self.settings = settings or preferences.settings()
        self.output = job_folder_for(clip, self.settings.job_folder)
        self.client: backend_client.ReconstructionJob | None = None
        self.scene_import: importer.SceneImport | None = None
        self.finished = False
        self.error = ""
        self.error_code = ""
        self.started_at = 0.0
        self.track_file: Path | None = None
        """The Movie Clip's solved camera written for the backend (beside the job folder), when it has one."""

    def start(self) -> None:
        """Send the request; raises BackendError (nothing changed) when the backend cannot start."""
        global _active
        if active_job() is not None:
            raise backend_client.BackendError("a reconstruction is already running; cancel it first")
        if not self.clip:
            raise backend_client.BackendError("choose a clip first (a file, a folder or a Movie Clip)")
        options = self.settings.backend_options()
        clip = self.movie_clip()
        try:
            if camera_track.has_solved_camera(clip):  # the artist's solve replaces the backend's own
                self.track_file = camera_track.write_camera_track(
                    clip, self.scene, self.output.with_name(self.output.name + ".camera_track.json"))
                options = {**options, "camera_track": str(self.track_file)}
            process = backend(self.settings.backend_python)
            self.client = backend_client.ReconstructionJob(
                process, self.clip, self.output, options, hang_timeout_s=self.settings.hang_timeout_s,
            )
            self.client.start()
        except camera_track.TrackError as exc:
            self._remove_track_file()
            raise backend_client.BackendError(
                f"the Movie Clip {clip.name!r}'s solved camera cannot be used: {exc}") from None
        except Exception:
            self._remove_track_file()
            raise
        self.started_at = time.monotonic()
        _active = self
        props = self.scene.fire3d
        props.running, props.stage, props.progress, props.error = True, "starting", 0.0, ""
        props.check_findings, props.check_waiting = "", False

    def go_on(self) -> None:
        """Continue a job that waits after its capture check."""
        if self.client is not None:
            self.client.go_on()
            self.scene.fire3d.check_waiting = False

    def movie_clip(self) -> bpy.types.MovieClip | None:
        """The loaded Movie Clip this job reconstructs, if the clip is one (the panel's choice first)."""
        props = self.scene.fire3d
        chosen = props.movie_clip if props.source == "MOVIECLIP" else None
        for clip in ([chosen] if chosen is not None else []) + list(bpy.data.movieclips):
            path = movie_clip_input(clip)
            if path and Path(path).absolute() == Path(self.clip).absolute():
                return clip
        return None

    def cancel(self) -> None:
        if self.client is not None and not self.finished:
            self.client.cancel()
            self.scene.fire3d.stage = "cancelling"

    def step(self, timeout_s: float = 0.0) -> bool:
        """Handle what the backend sent (waiting up to ``timeout_s``); True once the job has ended."""
        if self.finished:
            return True
        events = self.client.wait(timeout_s) if timeout_s > 0 else self.client.poll()
        for event in events:
            try:
                self._handle(event)
            except Exception as exc:  # a bad GLB / scene.json / event, or Blender refused data: end the job cleanly
                message = (f"the backend's result could not be imported: {exc}" if isinstance(exc, SceneFormatError)
                           else str(importer.as_import_error(exc, "the backend's result")))
                try:
                    self.client.cancel()
                except Exception as stop_exc:  # the backend is gone already; the import is undone all the same
                    message += f" (stopping the backend failed too: {stop_exc})"
                self._fail("bad_scene", message)
            if self.finished:
                break
        return self.finished

    def run_blocking(self, poll_s: float = 0.5) -> None:
        """Background mode: the same event handling, without an event loop."""
        while not self.step(timeout_s=poll_s):
            pass

    def _ensure_import(self) -> importer.SceneImport:
        if self.scene_import is None:
            name = Path(self.clip.rstrip("/\\")).stem or "scene"
            self.scene_import = importer.SceneImport(self.scene, name, source_job=str(self.output))
        return self.scene_import

    def _handle(self, event: dict) -> None:
        kind = event["event"]
        props = self.scene.fire3d
        if kind == "check":
            report = event.get("report") or {}
            props.check_findings = "\n".join(
                f"{f.get('severity', '')}: {f.get('message', '')} {f.get('advice', '')}".strip()
                for f in report.get("findings", []) if isinstance(f, dict))
            props.check_waiting = bool(event.get("waiting"))
            if props.check_waiting:
                props.stage = "capture check: waiting for Go on or Cancel"
                if bpy.app.background:  # nobody to ask: the findings stay in the scene and in scene.json
                    self.go_on()
        elif kind == "progress":
            props.stage = f"{event.get('stage', '')}: {event.get('message', '')}".strip(": ")
            props.progress = min(max(float(event.get("fraction", 0.0)), 0.0), 1.0)
        elif kind == "object" and not self.client.cancelling:
            entry = parse_object(event["object"], "object event")
            # The backend sends the absolute path of each file, complete when the event is sent, in
            # the temporary folder it announced; anything else waits for the finished folder at "done".
            folder = self.client.partial
            mesh = (event.get("files") or {}).get("mesh")
            if folder is not None and mesh and Path(mesh) == folder / entry.mesh and Path(mesh).is_file():
                # the job may finish while this object is imported: its temporary folder is then renamed
                # into place, and the object's other files (collision pieces) are found there
                self._ensure_import().add_object(entry, [folder, self.output])
        elif kind == "done":
            manifest = read_scene(Path(event["scene"]).parent)
            scene_import = self._ensure_import()
            for entry in manifest.objects:
                if entry.id not in scene_import.objects:
                    scene_import.add_object(entry, [manifest.folder])
            scene_import.add_camera_path(manifest.cameras, self.movie_clip())
            self.finished = True
            props.running, props.progress, props.stage = False, 1.0, "done"
            props.last_objects = sum(entry.kind == "object" for entry in manifest.objects)
            props.last_scene = str(manifest.folder)
            props.last_timings = ", ".join(f"{k}={v:.2f}" for k, v in manifest.timings_s.items())
        elif kind == "error":
            self._fail(event.get("code", "error"), event.get("message", "the backend failed"))

    def _remove_track_file(self) -> None:
        if self.track_file is not None:
            self.track_file.unlink(missing_ok=True)
            self.track_file = None

    def _fail(self, code: str, message: str) -> None:
        self._remove_track_file()
        if self.scene_import is not None:
            self.scene_import.discard()
            self.scene_import = None
        self.finished = True
        self.error_code, self.error = code, message
        props = self.scene.fire3d
        props.running, props.progress, props.check_waiting = False, 0.0, False
        props.stage = "cancelled" if code == "cancelled" else "failed"
        props.error = "" if code == "cancelled" else message

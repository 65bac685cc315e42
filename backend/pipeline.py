"""The whole job: capture in, scene folder out.

``reconstruct_scene`` runs the stages in order (capture → perception → reconstruction →
meshing, UV, baking → export) with the engines the configuration names, reports progress
and checks the job's cancellation token between units of work. It writes into the folder it
is given; ``run_reconstruction`` is the same job behind :func:`backend.output.output_folder`
(checked target, temporary sibling, rename when complete), for entries that own their output
(the CLI, benchmarks, batch runs; the server opens the folder itself to announce it).
"""

import concurrent.futures
import contextlib
import time
from pathlib import Path

import numpy as np

from backend.config import ReconstructConfig
from backend.job import Job
from backend.settings import to_dict


def reconstruct_scene(input_path: str | Path, folder: str | Path, config: ReconstructConfig,
                      job: Job | None = None) -> Path:
    """Reconstruct ``input_path`` into ``folder`` (absent or empty); return its scene.json path."""
    from backend.export.collision import VhacdWorkers

    physics = config.physics
    # The children that decompose concave objects start now and warm up while perception leaves a core
    # idle; they are gone when the job ends, however it ends.
    vhacd = (VhacdWorkers() if physics.decompose_overlapping and physics.decomposition == "vhacd"
             else contextlib.nullcontext())
    with vhacd as workers:
        return _reconstruct(input_path, folder, config, job or Job(), workers)


def _reconstruct(input_path: str | Path, folder: str | Path, config: ReconstructConfig, job: Job,
                 vhacd) -> Path:
    from backend.capture import read_capture
    from backend.engines import choose_engines
    from backend.export.scene_writer import camera_path, plan_physics, write_scene
    from backend.meshing.assets import build_assets
    from backend.perception.engines import ENGINES as PERCEPTION
    from backend.reconstruction.engines import ENGINES as RECONSTRUCTION
    from backend.reconstruction.room import estimate_room

    choice = choose_engines(config)
    perception = PERCEPTION.create(choice.perception, config)
    reconstruction = RECONSTRUCTION.create(choice.reconstruction, config)
    timings: dict[str, float] = {}
    Path(folder).mkdir(parents=True, exist_ok=True)

    start = time.perf_counter()
    job.report("capture", 0.0, f"reading {input_path}")
    capture = read_capture(input_path, config.capture, job)
    capture_check = None

    def run_check() -> dict:
        from backend.capture.check import check_capture, write_check

        check = check_capture(capture)
        write_check(capture, check, folder)
        job.capture_checked(check.to_json(), Path(folder) / "capture_check.png", ask=config.capture.check == "ask")
        return {"ok": check.ok, "findings": [f.sentence() for f in check.findings]}

    if config.capture.check == "ask":  # a capture with a problem waits for the user before the long stages
        job.report("capture", 0.8, "checking the capture")
        capture_check = run_check()
    timings["capture"] = time.perf_counter() - start

    # A check that only reports is measured while perception runs (OpenCV and NumPy release the GIL,
    # and perception leaves a core idle at times); its report is in before reconstruction starts.
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as background:
        report = background.submit(run_check) if config.capture.check == "report" else None
        t = time.perf_counter()
        job.report("perception", 0.0, f"{len(capture.frames)} frames")
        instances = perception.perceive(capture, job)
        if report is not None:
            capture_check = report.result()
        timings["perception"] = time.perf_counter() - t
        job.report("perception", 1.0, f"{len(instances.objects)} objects")

    t = time.perf_counter()
    object_fields = reconstruction.reconstruct(capture, instances, job)
    room = estimate_room(instances, np.stack([f.T_world_cam[:3, 3] for f in capture.frames]))
    timings["reconstruction"] = time.perf_counter() - t
    job.report("reconstruction", 1.0, f"{len(object_fields)} objects completed")

    bg = instances.background
    room_colour = (np.asarray(instances.colors)[bg.point_indices].mean(axis=0) if bg is not None
                   and len(bg.point_indices) else np.full(3, 0.6))
    room_attrs = np.tile(np.r_[room_colour, 0.8, 0.0].astype(np.float32), (len(room.vertices), 1))
    job.report("meshing", 0.0, f"meshing {len(object_fields)} objects")
    # Settling and collision shapes need only the geometry: they are worked out while the meshes are
    # unwrapped and baked, and export waits for them (the wait counts as export).
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as background:
        planned = []

        def plan(geometry):
            planned.append(background.submit(plan_physics, geometry, config.physics, config.export.settle,
                                             job=job, report=False, vhacd=vhacd))

        assets, stage_times = build_assets(capture, object_fields, room, config.meshing, device=config.device,
                                           room_attributes=room_attrs, job=job, geometry_ready=plan)
        timings.update(stage_times)
        job.report("export", 0.0, f"writing {len(assets)} objects")

        timings["total"] = time.perf_counter() - start
        capture_info = {"path": str(Path(input_path).absolute()), "frames": len(capture.frames),
                        "leveling_rotation": capture.leveling_rotation,
                        "leveling_translation": capture.leveling_translation}
        if capture.estimated is not None:  # RGB-only input: how poses, depth and scale were estimated
            capture_info["estimated"] = capture.estimated
        scene_json = write_scene(assets, folder, engine=choice.name, engine_reason=choice.reason,
                                 capture_info=capture_info, timings=timings, physics=config.physics,
                                 settle=config.export.settle, scene_glb=config.export.scene_glb,
                                 usd=config.export.usd, config=to_dict(config), cameras=camera_path(capture),
                                 capture_check=capture_check, physics_plan=planned[0] if planned else None,
                                 job=job)
    job.report("export", 1.0, "done")
    return scene_json


def run_reconstruction(input_path: str | Path, output: str | Path, config: ReconstructConfig,
                       job: Job | None = None, overwrite: bool = False) -> Path:
    """:func:`reconstruct_scene` into ``output``, atomically; return the final scene.json path."""
    from backend.output import output_folder

    with output_folder(output, "scene", overwrite=overwrite, inputs=[input_path],
                       token=job.token if job is not None else None) as tmp:
        reconstruct_scene(input_path, tmp, config, job)
    return Path(output).absolute() / "scene.json"

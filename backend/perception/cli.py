"""``python -m backend perceive CAPTURE -o OUT``: find the objects of a capture, write a scene folder.

The scene folder (DESIGN.md) holds each object's box, score and the convex hull of its points as
its mesh (complete meshes come from reconstruction), plus ``instances.npz`` (the fused points
and the instance of each) and ``topdown.png`` (boxes over the cloud seen from above).
"""

import argparse


def add_arguments(p: argparse.ArgumentParser) -> None:
    from backend import config

    p.usage = "%(prog)s INPUT -o OUTPUT [--overwrite] [settings...]"
    p.add_argument("input", help="capture folder (any supported RGB-D format)")
    p.add_argument("-o", "--output", required=True,
                   help="scene folder to write: new or empty (or a previous scene folder with --overwrite)")
    p.add_argument("--overwrite", action="store_true", help="replace a previous FIRE3D scene folder at --output")
    config.add_arguments(p, sections=("capture", "perception"), top_level=False)


def _hull_in_object_frame(points, obb):
    """The convex hull of an instance's points in its object frame; its box when the points are flat."""
    import numpy as np
    import trimesh

    from backend.geometry import transform_points

    local = transform_points(np.linalg.inv(obb.pose), points)
    try:
        hull = trimesh.convex.convex_hull(local)
        if hull.volume > 1e-9:
            return hull
    except Exception:  # qhull refuses flat or too few points  # noqa: BLE001
        pass
    box = trimesh.creation.box(obb.extents)
    box.apply_translation([0, 0, obb.extents[2] / 2])
    return box


def instance_assets(instances) -> list:
    """One ObjectAsset per instance: convex hull mesh, mean colour, box and score."""
    import numpy as np

    from backend.export.plain_asset import asset_from_mesh

    assets = []
    for inst in instances.instances:
        points = instances.points[inst.point_indices]
        colour = np.clip(instances.colors[inst.point_indices].mean(axis=0) * 255, 0, 255)
        asset = asset_from_mesh(_hull_in_object_frame(points, inst.obb), inst.obb.pose, inst.id, kind=inst.kind,
                                color=colour, confidence=inst.score,
                                name="background" if inst.kind == "background" else inst.id.replace("obj_", "object_"))
        asset.obb = inst.obb  # the perceived box, not the hull's bounds
        if inst.support is not None:
            asset.extras["support"] = inst.support
        assets.append(asset)
    return assets


def write_instances_npz(instances, path) -> None:
    """``points`` (N, 3) float32, ``colors`` (N, 3) float32, ``instance`` (N,) int32 index into
    ``ids`` (−1: no instance), ``ids``, ``kinds`` and ``scores`` per instance."""
    import numpy as np

    instance = np.full(len(instances.points), -1, np.int32)
    for k, inst in enumerate(instances.instances):
        instance[inst.point_indices] = k
    np.savez_compressed(path, points=instances.points.astype(np.float32), colors=instances.colors.astype(np.float32),
                        instance=instance, ids=np.array([i.id for i in instances.instances]),
                        kinds=np.array([i.kind for i in instances.instances]),
                        scores=np.array([i.score for i in instances.instances], np.float32))


def run(args: argparse.Namespace) -> int:
    import time

    from backend import config
    from backend.capture import read_capture
    from backend.engines import choose_engines
    from backend.errors import Fire3DError
    from backend.export.scene_writer import write_scene
    from backend.job import CancelToken, Job, stop_on_signals
    from backend.output import output_folder
    from backend.perception.engines import ENGINES
    from backend.perception.topdown import draw_topdown
    from backend.settings import to_dict

    settings = config.from_arguments(args)
    choice = choose_engines(settings)
    engine = ENGINES.create(choice.perception, settings)
    token = CancelToken()
    with stop_on_signals(token), output_folder(args.output, "scene", overwrite=args.overwrite,
                                               inputs=[args.input], token=token) as tmp:
        t0 = time.perf_counter()
        capture = read_capture(args.input, settings.capture)
        t1 = time.perf_counter()
        instances = engine.perceive(capture, Job(token=token))
        t2 = time.perf_counter()
        if instances.background is None:
            raise Fire3DError(f"{args.input}: no floor or walls were found, so there is no background; "
                              "capture more of the room around the objects.")
        write_scene(instance_assets(instances), tmp, engine=choice.perception, engine_reason=choice.reason,
                    capture_info={"path": capture.source, "frames": len(capture.frames),
                                  "leveling_rotation": capture.leveling_rotation,
                                  "leveling_translation": capture.leveling_translation},
                    timings={"capture": t1 - t0, "perception": t2 - t1, "total": t2 - t0},
                    settle=False, config=to_dict(settings))
        write_instances_npz(instances, tmp / "instances.npz")
        draw_topdown(instances, tmp / "topdown.png")
    stages = "  ".join(f"{k} {v:.2f} s" for k, v in instances.timings_s.items())
    print(f"wrote {args.output}: {len(instances.objects)} objects + background ({stages})")
    return 0

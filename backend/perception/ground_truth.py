"""The ``ground_truth`` perception engine: a benchmark capture's own labels instead of perception.

It isolates reconstruction from perception (``--perception.engine ground_truth``, or
``--gt-perception``).

Each fused point takes the instance label of the pixel it was observed at (its
representative observation) in the benchmark's instance images; boxes are the GT boxes.
"""

from pathlib import Path

import numpy as np

from backend.capture.ground_truth import GroundTruth, load_ground_truth
from backend.capture.observations import FusedCloud
from backend.capture.types import Capture
from backend.errors import Fire3DError
from backend.geometry import OBB
from backend.perception.types import Instance, Instances


def point_labels(capture: Capture, cloud: FusedCloud, gt: GroundTruth) -> np.ndarray:
    """(N,) instance value of every fused point (0 unlabelled, 1 background, k + 2 object k).

    A frame's instance image has the stem of its colour image (``rgb/000012.png`` →
    ``gt/instances/000012.png``), so subsampled captures (``--max-frames``) still match.
    """
    labels = np.zeros(len(cloud), np.int64)
    for f in np.unique(cloud.frame):
        frame = capture.frames[int(f)]
        image = gt.instances_of_frame(frame)
        sel = np.flatnonzero(cloud.frame == f)
        u, v = cloud.pixel[sel, 0], cloud.pixel[sel, 1]
        if image.shape != frame.depth.shape:
            raise Fire3DError(f"the ground-truth instance image of {frame.name} is not the size of the frame: read "
                              "the capture at its native size when using ground-truth perception (no --resize).")
        labels[sel] = image[v, u]
    return labels


def instances_from_ground_truth(capture: Capture, cloud: FusedCloud, gt: GroundTruth) -> Instances:
    labels = point_labels(capture, cloud, gt)
    insts = []
    bg = np.flatnonzero(labels == 1)
    for k, obj in enumerate(gt.objects):
        idx = np.flatnonzero(labels == obj.instance_value)
        if len(idx) == 0:
            continue  # never seen: nothing to reconstruct it from
        insts.append(Instance(id=f"obj_{k:03d}", kind="object", score=1.0, obb=obj.obb, point_indices=idx,
                              support=obj.extra.get("support")))
    if len(bg):
        p = cloud.points[bg]
        lo, hi = p.min(0), p.max(0)
        insts.insert(0, Instance(id="background", kind="background", score=1.0,
                                 obb=OBB((lo + hi) / 2, np.eye(3), hi - lo), point_indices=bg))
    return Instances(points=cloud.points, colors=cloud.colors, normals=cloud.normals, instances=insts)


class GroundTruthPerception:
    """Reads ``gt/`` of a benchmark capture (DESIGN.md, "Ground truth"); any other capture is refused."""

    def __init__(self, config):
        self.config = config.perception

    def perceive(self, capture: Capture, job) -> Instances:
        from backend.perception.pipeline import fuse

        if capture.gt_dir is None:
            raise Fire3DError(f"{capture.source} has no gt/ folder: ground-truth perception needs a benchmark "
                              "capture (python -m backend.eval.synth ...); use the geometric perception engine.")
        gt = load_ground_truth(Path(capture.gt_dir).parent)
        job.report("perception", 0.5, "ground-truth labels")
        return instances_from_ground_truth(capture, fuse(capture, self.config), gt)

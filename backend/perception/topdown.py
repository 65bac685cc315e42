"""A top-down picture of the fused cloud with every instance's box, for a person to check."""

from pathlib import Path

import numpy as np

from backend.box_iou import footprint
from backend.geometry import OBB
from backend.perception.types import Instances


def draw_topdown(instances: Instances, path: str | Path, gt_boxes: list[OBB] | None = None,
                 pixels_per_metre: float = 120.0) -> Path:
    """Write a PNG: points seen from above (background grey, objects coloured by instance),
    predicted boxes in their colour with id and score, ground-truth boxes (if given) thin white."""
    import cv2

    points = instances.points
    path = Path(path)
    if len(points) == 0:
        cv2.imwrite(str(path), np.zeros((64, 64, 3), np.uint8))
        return path
    lo = points[:, :2].min(axis=0) - 0.1
    hi = points[:, :2].max(axis=0) + 0.1
    size = np.ceil((hi - lo) * pixels_per_metre).astype(int) + 1
    image = np.full((size[1], size[0], 3), 30, np.uint8)

    def to_px(xy: np.ndarray) -> np.ndarray:
        px = (xy - lo) * pixels_per_metre
        return np.stack([px[:, 0], size[1] - 1 - px[:, 1]], axis=1).astype(np.int32)

    palette = (np.random.default_rng(1).uniform(80, 255, (max(len(instances.instances), 1), 3))).astype(np.uint8)
    order = np.argsort(points[:, 2])  # higher points drawn last, as seen from above
    labels = np.full(len(points), -1)
    for k, inst in enumerate(instances.instances):
        if inst.kind == "object":
            labels[inst.point_indices] = k
    px = to_px(points[order, :2])
    colours = np.where(labels[order, None] >= 0, palette[np.maximum(labels[order], 0)], 90).astype(np.uint8)
    image[px[:, 1], px[:, 0]] = colours
    for box in gt_boxes or []:
        cv2.polylines(image, [to_px(footprint(box))], True, (255, 255, 255), 1)
    for k, inst in enumerate(instances.instances):
        if inst.kind != "object":
            continue
        colour = tuple(int(c) for c in palette[k])
        corners = to_px(footprint(inst.obb))
        cv2.polylines(image, [corners], True, colour, 2)
        cv2.putText(image, f"{inst.id[4:]} {inst.score:.2f}", tuple(corners.min(axis=0)), cv2.FONT_HERSHEY_SIMPLEX,
                    0.35, colour, 1, cv2.LINE_AA)
    cv2.imwrite(str(path), image[..., ::-1])
    return path

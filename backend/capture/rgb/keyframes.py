"""Parallax-based keyframe selection: keyframes spread evenly over how far the view moved, not over time.

A hand-held walk turns quickly at some moments and lingers at others; picking every n-th frame
leaves a few keyframe pairs with almost no overlap (structure from motion loses them) and many
near-identical ones. The image motion between consecutive candidate thumbnails (median dense
image shift, in thumbnail pixels) is accumulated along the sequence, and the keyframes are the
frames nearest to evenly spaced points of that running total.
"""

import cv2
import numpy as np

MIN_TOTAL_MOTION = 1.0
"""Thumbnail pixels: a sequence that moved less than this in total is spread evenly over time instead."""


def image_motion(a: np.ndarray, b: np.ndarray) -> float:
    """How far the view moved from grey thumbnail ``a`` to ``b``, in pixels: the larger of the global shift
    (phase correlation: turning, sliding, up to half the image) and the median dense optical flow (walking
    forward, parallax), each of which misses what the other sees."""
    if a.shape != b.shape:
        return float(max(a.shape))
    a32, b32 = np.float32(a), np.float32(b)
    window = cv2.createHanningWindow(a.shape[::-1], cv2.CV_32F)
    (dx, dy), _ = cv2.phaseCorrelate(a32, b32, window)
    flow = cv2.calcOpticalFlowFarneback(a.astype(np.uint8), b.astype(np.uint8), None, 0.5, 3, 15, 3, 5, 1.2, 0)
    return max(float(np.hypot(dx, dy)), float(np.median(np.linalg.norm(flow, axis=2))))


def spread_by_motion(thumbnails: list[np.ndarray], count: int) -> list[int] | None:
    """``count`` indices into ``thumbnails`` (first and last kept) evenly spaced in accumulated image motion;
    None when the sequence barely moved (then an even spread over time is as good)."""
    n = len(thumbnails)
    if count >= n:
        return list(range(n))
    steps = [image_motion(thumbnails[i], thumbnails[i + 1]) for i in range(n - 1)]
    travelled = np.concatenate([[0.0], np.cumsum(steps)])
    if travelled[-1] < MIN_TOTAL_MOTION:
        return None
    chosen: list[int] = []
    for target in np.linspace(0.0, travelled[-1], count):
        i = int(np.argmin(np.abs(travelled - target)))
        if not chosen or i > chosen[-1]:
            chosen.append(i)
        elif chosen[-1] + 1 < n:
            chosen.append(chosen[-1] + 1)
    return sorted(set(chosen))

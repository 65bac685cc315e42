"""Multi-view stereo choices that decide which pixels get depth (``backend.capture.rgb.stereo``).

Each test builds the situation it pins with a handful of cameras looking down +z: sparse points on a
far wall and on a near object, textured planes rendered into grey images.
"""

import cv2
import numpy as np
import torch

from backend.capture.rgb import stereo
from backend.capture.rgb.config import EstimateConfig

K = np.array([[100.0, 0, 79.5], [0, 100.0, 59.5], [0, 0, 1]])


def test_sweep_reaches_a_near_object_this_frame_has_no_features_on():
    rng = np.random.default_rng(0)
    wall = np.column_stack([rng.uniform(-3, 3, 300), rng.uniform(-2, 2, 300), np.full(300, 5.0)])
    near = np.column_stack([rng.uniform(-0.2, 0.2, 40), rng.uniform(-0.2, 0.2, 40), np.full(40, 0.8)])
    behind = np.column_stack([rng.uniform(-0.2, 0.2, 40), rng.uniform(-0.2, 0.2, 40), np.full(40, -0.5)])
    beside = np.column_stack([np.full(40, 3.0), rng.uniform(-0.2, 0.2, 40), np.full(40, 0.3)])  # out of view
    points = np.vstack([wall, near, behind, beside])
    observed = np.arange(300)  # this frame matched only wall features; others triangulated the object
    near_end, far_end = stereo.sweep_range(points, observed, K, np.eye(4), 160, 120)
    assert 0.3 < near_end < 0.8  # not the 3 m the wall alone gives, nor pulled in by points out of view
    assert 5.0 < far_end < 10.0


def texture(h: int, w: int, seed: int = 0) -> np.ndarray:
    """Blocky random grey texture, like the synthetic rooms' fine noise (uint8)."""
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, (h // 4 + 1, w // 4 + 1), dtype=np.uint8)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_NEAREST)[:h, :w]


def render_plane(tex: np.ndarray, T_world_cam: np.ndarray, depth: float, size=(160, 120)) -> np.ndarray:
    """Grey image of a fronto-parallel textured plane z = ``depth`` (texture 1 px = 1 cm, centred)."""
    w, h = size
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    x = (u - K[0, 2]) / K[0, 0] * depth + T_world_cam[0, 3]
    y = (v - K[1, 2]) / K[1, 1] * depth + T_world_cam[1, 3]
    return cv2.remap(tex, (x * 100 + tex.shape[1] / 2).astype(np.float32),
                     (y * 100 + tex.shape[0] / 2).astype(np.float32), cv2.INTER_LINEAR)


def at(x: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = x
    return T


def view(grey: np.ndarray, T: np.ndarray) -> stereo.StereoView:
    return stereo.StereoView(torch.from_numpy(grey.astype(np.float32)), torch.from_numpy(K), torch.from_numpy(T),
                             (1.0, 5.0))


def test_a_surface_hidden_from_most_sources_still_gets_depth():
    # A wall 2 m away; in three of the five sources something near the camera covers the middle of the
    # reference's view (its own texture, as a near object would), so only two sources see the wall there.
    tex, occluder = texture(500, 500), texture(120, 160, seed=7)
    ref = view(render_plane(tex, at(0.0), 2.0), at(0.0))
    sources = []
    for x in (-0.15, 0.15, -0.3, 0.3, 0.45):
        grey = render_plane(tex, at(x), 2.0)
        if x in (-0.15, 0.15, -0.3):
            grey[30:90, 50:110] = occluder[30:90, 50:110]
        sources.append(view(grey, at(x)))
    config = EstimateConfig(stereo_depths=48)
    depth, cost = stereo.sweep(ref, sources, config)
    hidden = depth[40:80, 60:100].numpy()
    assert (np.abs(hidden - 2.0) < 0.04).mean() > 0.9
    # ...as a sure match, which one confirming neighbour keeps, not one averaged with the occluder's cost.
    assert (cost[40:80, 60:100].numpy() < config.strong_match_cost).mean() > 0.9


def render_before_wall(T_world_cam: np.ndarray, wall: np.ndarray, front: np.ndarray, half_width: float = 0.2,
                       half_height: float = 0.2, size=(160, 120)) -> tuple[np.ndarray, np.ndarray]:
    """Grey image and true depth of a textured rectangle (0.4 m square by default) at 1.2 m in front of a textured
    wall at 2.5 m."""
    w, h = size
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    x = (u - K[0, 2]) / K[0, 0] * 1.2 + T_world_cam[0, 3]
    y = (v - K[1, 2]) / K[1, 1] * 1.2 + T_world_cam[1, 3]
    inside = (np.abs(x) < half_width) & (np.abs(y) < half_height)
    grey = np.where(inside, render_plane(front, T_world_cam, 1.2), render_plane(wall, T_world_cam, 2.5))
    return grey, np.where(inside, 1.2, 2.5)


def sweep_before_wall(**rectangle) -> tuple[np.ndarray, np.ndarray]:
    """(depth, truth) of the reference view of :func:`render_before_wall`, from four sources beside it."""
    wall, front = texture(600, 600), texture(200, 200, seed=3)
    ref, truth = render_before_wall(at(0.0), wall, front, **rectangle)
    sources = [view(render_before_wall(at(x), wall, front, **rectangle)[0], at(x)) for x in (-0.2, -0.1, 0.1, 0.2)]
    depth, _ = stereo.sweep(view(ref, at(0.0)), sources, EstimateConfig(stereo_depths=48))
    return depth.numpy(), truth


def fattened(depth: np.ndarray, truth: np.ndarray) -> int:
    """Wall pixels given a depth nearer than the wall."""
    return int(np.sum((depth > 0) & (truth == 2.5) & (depth < 0.9 * 2.5)))


def test_an_object_does_not_bleed_onto_the_wall_behind_it():
    # A matching window that straddles the square's silhouette takes the square's depth, so without care the
    # square grows by a rim of pixels at its depth over the wall (and the edge gets depths in between):
    # perception then joins it to whatever stands behind it. A stray pixel on its outline is no rim.
    depth, truth = sweep_before_wall()
    got = depth > 0
    assert fattened(depth, truth) < 0.01 * np.sum(truth == 1.2)
    assert got[truth == 2.5].mean() > 0.95 and got[truth == 1.2].mean() > 0.7  # both surfaces keep their depth


def test_a_pole_narrower_than_the_matching_window_keeps_its_depth():
    # Every pixel of a thin pole (a lamp's, a chair leg) is beside the farther wall, where the sweep's window
    # straddles the edge: dropping them all left 1 % of a 4 px pole and 38 % of an 8 px one at the right depth.
    # A smaller window matched again on each decides for the pole without bringing the wall-side rim back.
    for half_width, share in ((0.02, 0.3), (0.05, 0.7)):  # 4 and 8 px wide
        depth, truth = sweep_before_wall(half_width=half_width, half_height=1.0)
        pole = truth == 1.2
        assert (np.abs(depth[pole] - 1.2) < 0.05).mean() > share
        assert fattened(depth, truth) < 0.1 * pole.sum()


def test_depth_is_checked_against_the_nearest_frames_beyond_the_stereo_sources():
    views = [view(np.zeros((120, 160)), at(0.1 * i)) for i in range(6)]
    checks = stereo.consistency_neighbours(views, [[4], [0], [1], [2], [3], [4]], 3)
    assert checks[0] == [4, 1, 2]  # the source first, then the nearest others
    assert checks[5] == [4, 3, 2]


def test_the_native_cost_volume_runs_on_every_thread_while_the_rest_of_stereo_holds_one(monkeypatch):
    """The native kernel shares torch's OpenMP runtime: while estimate_depth holds torch at one thread (its small
    tensor operations), the kernel must get the caller's threads back, or it runs on one core of two."""
    import pytest

    native = stereo._native()
    if native is None:
        pytest.skip("native module not built")
    seen = []

    class Spy:
        def plane_sweep_cost(self, *args):
            seen.append(torch.get_num_threads())
            return native.plane_sweep_cost(*args)

    monkeypatch.setattr(stereo, "_native", lambda: Spy())
    tex = texture(500, 500)
    views = [view(render_plane(tex, at(x), 2.0), at(x)) for x in (0.0, 0.15, 0.3)]
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        depth = stereo.estimate_depth(views, [[1, 2], [0, 2], [0, 1]], EstimateConfig(stereo_views=2))
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)
    assert seen == [2, 2, 2]
    assert (np.abs(depth[0][40:80, 60:100] - 2.0) < 0.04).mean() > 0.9


def test_smoothing_calms_matching_noise_on_a_slanted_floor_and_keeps_an_object_edge():
    # Matching noise comes in blobs a few pixels wide (a far wall scattered by ±10 cm and made slabs in front of it).
    # Averaging inverse depth over neighbours of about the same depth must calm it without moving the plane
    # (inverse depth is affine on a plane, even a slanted one) or smearing an object's edge onto what is behind.
    v, u = np.mgrid[0:120, 0:160].astype(np.float64)
    floor = 1 / (0.2 + 0.004 * v + 0.0005 * u)  # 1.6 to 5 m, slanted both ways
    rng = np.random.default_rng(0)
    blobs = cv2.resize(rng.normal(0, 0.02, (40, 54)), (160, 120), interpolation=cv2.INTER_LINEAR)
    box = (np.abs(u - 80) < 15) & (np.abs(v - 60) < 15)
    truth = np.where(box, 1.2, floor)
    noisy = truth * (1 + blobs)
    noisy[::7, ::5] = 0  # pixels without depth stay without
    out = stereo.smooth_depth(torch.from_numpy(noisy.astype(np.float32)), 3).numpy()
    assert np.array_equal(out > 0, noisy > 0)
    on_floor = (out > 0) & ~box
    before, after = (noisy - truth) / truth, (out - truth) / truth
    assert np.sqrt(np.mean(after[on_floor] ** 2)) < 0.7 * np.sqrt(np.mean(before[on_floor] ** 2))
    assert abs(np.median(after[on_floor])) < 0.002  # the floor stays where it is
    rim = on_floor & (np.abs(u - 80) < 19) & (np.abs(v - 60) < 19)  # floor pixels within 4 px of the box
    assert np.all(np.abs(after[rim]) < 0.08) and np.all(np.abs(after[box & (out > 0)]) < 0.08)

"""RGB-only captures: poses, depth and scale estimated from a video or photos, and the input refused plainly.

Inputs are made here: textured synthetic rooms rendered as RGB only (``backend.eval.synth``),
a textured plane for the stereo kernel, blank walls, a tripod pan (a room rendered from one
point, turning), a single photo, corrupt files.
"""

import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from backend.capture.rgb import stereo
from backend.capture.rgb.config import EstimateConfig
from backend.capture.rgb.keyframes import spread_by_motion
from backend.cli import main
from backend.eval.rgb import pose_scores, umeyama

REPO = Path(__file__).resolve().parent.parent


def texture(h: int, w: int, seed: int = 0) -> np.ndarray:
    """Blocky random grey texture, like the synthetic rooms' fine noise (uint8)."""
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, (h // 4 + 1, w // 4 + 1), dtype=np.uint8)
    return cv2.resize(small, (w, h), interpolation=cv2.INTER_NEAREST)[:h, :w]


def look_down_z(x: float) -> np.ndarray:
    T = np.eye(4)
    T[0, 3] = x
    return T


def render_plane(tex: np.ndarray, K: np.ndarray, T_world_cam: np.ndarray, depth: float, size) -> np.ndarray:
    """Grey image of a fronto-parallel textured plane z = ``depth`` (texture 1 px = 1 cm, centred)."""
    w, h = size
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    x = (u - K[0, 2]) / K[0, 0] * depth + T_world_cam[0, 3]
    y = (v - K[1, 2]) / K[1, 1] * depth + T_world_cam[1, 3]
    map_x = (x * 100 + tex.shape[1] / 2).astype(np.float32)
    map_y = (y * 100 + tex.shape[0] / 2).astype(np.float32)
    return cv2.remap(tex, map_x, map_y, cv2.INTER_LINEAR)


def test_plane_sweep_finds_a_textured_plane_within_two_percent():
    K = np.array([[80.0, 0, 39.5], [0, 80.0, 29.5], [0, 0, 1]])
    tex = texture(400, 400)
    poses = [look_down_z(x) for x in (0.0, -0.15, 0.15, 0.3)]
    views = [stereo.StereoView(torch.from_numpy(render_plane(tex, K, T, 2.0, (80, 60)).astype(np.float32)),
                               torch.from_numpy(K), torch.from_numpy(T), (1.0, 5.0)) for T in poses]
    config = EstimateConfig(stereo_depths=48, min_consistent_views=1)
    depth = stereo.estimate_depth(views, [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]], config)[0]
    inner = depth[8:-8, 8:-8]
    assert (inner > 0).mean() > 0.9
    assert np.median(np.abs(inner[inner > 0] - 2.0)) / 2.0 < 0.02


def test_plane_sweep_leaves_a_blank_wall_empty():
    K = np.array([[80.0, 0, 39.5], [0, 80.0, 29.5], [0, 0, 1]])
    flat = torch.full((60, 80), 128.0)
    views = [stereo.StereoView(flat, torch.from_numpy(K), torch.from_numpy(look_down_z(x)), (1.0, 5.0))
             for x in (0.0, 0.2)]
    depth = stereo.estimate_depth(views, [[1], [0]], EstimateConfig(stereo_depths=16))[0]
    assert not np.any(depth > 0)


def test_sim3_alignment_undoes_scale_rotation_and_shift():
    rng = np.random.default_rng(0)
    truth = [look_down_z(0.0) for _ in range(10)]
    for T in truth:
        T[:3, 3] = rng.normal(size=3)
    angle = 0.7
    R = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
    estimated = []
    for T in truth:
        E = T.copy()
        E[:3, 3] = 0.5 * R @ T[:3, 3] + [1, 2, 3]
        estimated.append(E)
    scores = pose_scores(estimated, truth)
    assert scores["ate_cm"] < 1e-6
    assert abs(scores["scale_error_pct"] - 50.0) < 1e-6  # the estimate is half the true size
    s, _, _ = umeyama(np.stack([E[:3, 3] for E in estimated]), np.stack([T[:3, 3] for T in truth]))
    assert abs(s - 2.0) < 1e-9


def test_keyframes_follow_the_image_motion_not_the_clock():
    tex = texture(120, 400, seed=3)
    # The view slides slowly for 30 frames, then quickly for 10: the fast part deserves as many keyframes.
    offsets = list(np.linspace(0, 60, 30)) + list(np.linspace(64, 240, 10))
    thumbs = [tex[:, int(o):int(o) + 160].astype(np.float32) for o in offsets]
    chosen = spread_by_motion(thumbs, 10)
    assert chosen[0] == 0 and chosen[-1] == len(thumbs) - 1
    assert sum(i >= 30 for i in chosen) >= 5


# ---- bad input: a clear message, exit 2, nothing written -------------------------------------------------------


def refuse(capsys, source: Path, *phrases: str) -> None:
    out = source.parent / "out"
    assert main(["capture", str(source), "-o", str(out)]) == 2
    message = capsys.readouterr().err
    for phrase in phrases:
        assert phrase in message, message
    assert "Traceback" not in message
    assert not out.exists()
    assert not list(source.parent.glob(".out*"))


def write_photos(folder: Path, images) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for i, img in enumerate(images):
        assert cv2.imwrite(str(folder / f"IMG_{i:04d}.jpg"), img)
    return folder


def test_single_photo_is_refused_with_the_reason(tmp_path, capsys):
    photo = write_photos(tmp_path / "one", [cv2.cvtColor(texture(240, 320), cv2.COLOR_GRAY2BGR)]) / "IMG_0000.jpg"
    refuse(capsys, photo, "single photo", "learned model", "video")


def test_blank_walls_are_refused_with_the_reason(tmp_path, capsys):
    rng = np.random.default_rng(1)
    walls = [np.clip(np.full((240, 320, 3), 180 + 8 * i, np.float32) + rng.normal(0, 0.5, (240, 320, 3)), 0, 255)
             .astype(np.uint8) for i in range(12)]
    refuse(capsys, write_photos(tmp_path / "walls", walls), "almost no texture", "walk sideways")


def test_tripod_pan_is_refused_with_the_reason(tmp_path, capsys):
    from backend.eval.synth import _texture_everything
    from backend.eval.synth.render_raycast import RaycastRenderer
    from backend.eval.synth.scene import build_scene
    from backend.geometry import look_at

    scene = build_scene("cluttered", 2)
    _texture_everything(scene)
    renderer = RaycastRenderer(scene)
    K = np.array([[160.0, 0, 159.5], [0, 160.0, 119.5], [0, 0, 1]])
    eye = np.array([0.0, 0.0, 1.5])  # a camera on a tripod in the middle of the room, turning on the spot
    views = []
    for yaw in np.radians(np.linspace(0, 60, 12)):
        T = look_at(eye, eye + [np.cos(yaw), np.sin(yaw), -0.3])
        views.append(cv2.cvtColor(renderer.render(K, T, 320, 240).rgb, cv2.COLOR_RGB2BGR))
    refuse(capsys, write_photos(tmp_path / "pan", views), "turned on the spot", "walk sideways")


def test_corrupt_video_and_unreadable_photo_are_refused(tmp_path, capsys):
    (tmp_path / "clip.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42 this is not a video" * 20)
    refuse(capsys, tmp_path / "clip.mp4", "clip.mp4")
    folder = write_photos(tmp_path / "photos", [cv2.cvtColor(texture(240, 320, s), cv2.COLOR_GRAY2BGR)
                                                 for s in range(9)])
    (folder / "IMG_0004.jpg").write_bytes(b"\xff\xd8\xff truncated")
    refuse(capsys, folder, "IMG_0004.jpg", "corrupt")


# ---- end to end ---------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_textured_room_as_rgb_only_gets_metric_poses_and_depth(tmp_path):
    from backend.capture import read_capture
    from backend.capture.ground_truth import load_ground_truth
    from backend.eval.rgb import depth_scores, rgb_only_copy
    from backend.eval.synth import generate_scene

    # A hand-held walk through a furnished room, as a user films one (the one-sided tier's walk-through);
    # small: seconds, not minutes. Not the loop tiers' 40 key views: their frames are up to 1.5 m and
    # 150° apart (where objects block the loop the camera falls back to the room centre), a photo set
    # no user shoots, which SfM rightly cannot chain into one model.
    room = generate_scene("one_sided", 12, tmp_path / "room", 192, 144, 40, textured=True)
    truth = read_capture(room)
    eyes = np.array([f.T_world_cam[:3, 3] for f in truth.frames])
    assert np.linalg.norm(np.diff(eyes, axis=0), axis=1).max() < 0.3 and np.ptp(eyes[:, :2], axis=0).max() > 2.0
    rgb_only = rgb_only_copy(truth, tmp_path / "rgb_only")
    out = tmp_path / "capture"
    result = subprocess.run([sys.executable, "-m", "backend", "capture", str(rgb_only), "-o", str(out)], cwd=REPO,
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    meta = json.loads((out / "capture.json").read_text())
    assert meta["estimated"]["poses"] == "sfm" and meta["estimated"]["depth"] == "mvs"
    assert meta["estimated"]["scale"]["source"] in ("camera_height", "table_height")
    assert meta["up"] == [0.0, 0.0, 1.0]
    estimated = meta["estimated"]
    assert estimated["registered"] >= 0.8 * estimated["keyframes"] and len(meta["frames"]) == estimated["registered"]
    assert all(f["source"].endswith(".png") and "depth" in f and "K" in f for f in meta["frames"])

    estimated = read_capture(out)
    index = [int(f.source.split(".")[0]) for f in estimated.frames]
    poses = pose_scores([f.T_world_cam for f in estimated.frames], [truth.frames[i].T_world_cam for i in index])
    assert poses["ate_cm"] < 3.0
    assert poses["scale_error_pct"] < 15.0
    gt = load_ground_truth(room)
    depth = depth_scores([f.depth for f in estimated.frames], [truth.frames[i].depth for i in index],
                         [gt.instances(i) for i in index], scale=poses["alignment_scale"])
    assert depth["abs_rel"] < 0.05 and depth["delta1"] > 0.95
    assert depth["completeness"] > 0.25  # 192x144 frames: stereo at 96x72 keeps the surely matched quarter


SFM_IN_A_PROCESS = """
import json, sys
from backend.capture import readers, source
from backend.capture.rgb import sfm
from backend.capture.rgb.config import EstimateConfig
from backend.capture.types import CaptureConfig
options = CaptureConfig(estimate=EstimateConfig(enabled=False))
capture = source.load(readers.parse(sys.argv[1], options), options)
result = sfm.solve(capture.frames, [f.name for f in capture.frames], True, EstimateConfig())
print(json.dumps({i: [result.K[i].tolist(), result.T_world_cam[i].tolist()] for i in result.registered}))
"""


@pytest.mark.slow
def test_structure_from_motion_gives_the_same_cameras_in_separate_processes(tmp_path):
    # The same video reconstructed twice must give the same scene: bit for bit, process after process (threads,
    # seeds and memory layout differ between processes, never between two calls of one).
    from backend.capture import read_capture
    from backend.eval.rgb import rgb_only_copy
    from backend.eval.synth import generate_scene

    room = generate_scene("one_sided", 8, tmp_path / "room", 192, 144, 24, textured=True)
    rgb_only = rgb_only_copy(read_capture(room), tmp_path / "rgb_only")
    runs = [subprocess.run([sys.executable, "-c", SFM_IN_A_PROCESS, str(rgb_only)], cwd=REPO, capture_output=True,
                           text=True) for _ in range(2)]
    assert all(run.returncode == 0 for run in runs), runs[0].stderr + runs[1].stderr
    first, second = (json.loads(run.stdout.splitlines()[-1]) for run in runs)
    assert len(first) >= 12 and first == second


def test_native_cost_volume_matches_torch():
    fire3d_native = pytest.importorskip("fire3d_native")
    if not hasattr(fire3d_native, "plane_sweep_cost"):
        pytest.skip("fire3d_native was built without the stereo kernel")
    K = np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]])
    tex = texture(300, 300, seed=2)
    views = [stereo.StereoView(torch.from_numpy(render_plane(tex, K, look_down_z(x), 2.0, (64, 48)).astype(np.float32)),
                               torch.from_numpy(K), torch.from_numpy(look_down_z(x)), (1.0, 4.0))
             for x in (0.0, 0.1, -0.2)]
    depths = 1.0 / torch.linspace(1.0, 0.25, 12, dtype=torch.float64)
    native = stereo.cost_volume(views[0], views[1:], depths, 5, 1)
    reference = stereo._cost_volume_torch(views[0], views[1:], depths, 5, 1)
    assert native.shape == reference.shape == (12, 48, 64)
    assert float((native - reference).abs().max()) < 1e-3

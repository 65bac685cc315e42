"""Every capture reader round-trips a small scene written in its format: K, poses, depth and colours match."""

import json
import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from backend.capture import CaptureConfig, read_capture, readers
from backend.capture.rgb.config import EstimateConfig
from backend.capture.source import scale_intrinsics, select_keyframes
from backend.capture.types import Capture, Frame
from backend.capture.writer import write_capture
from backend.errors import Fire3DError

W, H = 32, 24
N_FRAMES = 3
GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])


class Scene:
    """Random colours, integer depth and rigid camera-to-world poses (OpenCV axes) for a few frames."""

    def __init__(self, seed: int = 0, n: int = N_FRAMES, width: int = W, height: int = H):
        rng = np.random.default_rng(seed)
        self.rgb = rng.integers(0, 256, (n, height, width, 3), dtype=np.uint8)
        self.depth_raw = rng.integers(500, 4000, (n, height, width)).astype(np.uint16)  # ~0.5-4 m in mm
        self.depth_raw[:, 0, 0] = 0  # an invalid pixel stays invalid
        self.K = np.array([[30.0, 0.0, width / 2 - 0.5], [0.0, 28.0, height / 2 - 0.5], [0.0, 0.0, 1.0]])
        self.poses = np.tile(np.eye(4), (n, 1, 1))
        self.poses[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
        self.poses[:, :3, 3] = rng.uniform(-2, 2, (n, 3))
        self.n = n

    def depth_m(self, scale: float) -> np.ndarray:
        return self.depth_raw.astype(np.float32) / np.float32(scale)


def read(path: Path, **options) -> Capture:
    # Reader tests look at the frames as read: RGB-only input is not sent on to pose and depth estimation.
    return read_capture(path, CaptureConfig(**{"level": False, "max_frames": 0,
                                               "estimate": EstimateConfig(enabled=False), **options}))


def write_png(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def write_depth(path: Path, raw: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), raw)


def decoded(path: Path) -> np.ndarray:
    """What a lossy (JPEG) file decodes to: the reference a reader must reproduce exactly."""
    return cv2.cvtColor(cv2.imread(str(path)), cv2.COLOR_BGR2RGB)


def rows(m: np.ndarray) -> str:
    return "\n".join(" ".join(f"{v:.17g}" for v in row) for row in np.atleast_2d(m)) + "\n"


def assert_frames(capture: Capture, scene: Scene, depth_scale: float, rgb=None, K=None, poses=None, atol=0.0):
    rgb = scene.rgb if rgb is None else rgb
    poses = scene.poses if poses is None else poses
    assert len(capture.frames) == len(rgb)
    for i, frame in enumerate(capture.frames):
        np.testing.assert_array_equal(frame.rgb, rgb[i])
        np.testing.assert_array_equal(frame.depth, scene.depth_m(depth_scale)[i])
        np.testing.assert_array_equal(frame.K, scene.K if K is None else K)
        np.testing.assert_allclose(frame.T_world_cam, poses[i], rtol=0, atol=atol)


def write_nerfstudio(root: Path, s: Scene) -> dict:
    frames = []
    for i in range(s.n):
        write_png(root / "images" / f"frame_{i:05d}.png", s.rgb[i])
        write_depth(root / "depth" / f"frame_{i:05d}.png", s.depth_raw[i])
        frames.append({"file_path": f"images/frame_{i:05d}.png", "depth_file_path": f"depth/frame_{i:05d}.png",
                       "transform_matrix": (s.poses[i] @ GL_TO_CV).tolist()})  # OpenGL camera axes on disk
    meta = {"fl_x": s.K[0, 0], "fl_y": s.K[1, 1], "cx": s.K[0, 2], "cy": s.K[1, 2], "w": W, "h": H,
            "camera_model": "OPENCV", "frames": frames}
    (root / "transforms.json").write_text(json.dumps(meta))
    return meta


def test_nerfstudio_round_trip(tmp_path):
    s = Scene(1)
    meta = write_nerfstudio(tmp_path, s)
    frames = meta["frames"]
    assert readers.detect_format(tmp_path) == "nerfstudio"
    assert_frames(read(tmp_path), s, 1000.0)

    # Per-frame intrinsics and a depth unit key override the global ones.
    frames[1].update(fl_x=40.0, fl_y=41.0, cx=16.0, cy=12.0)
    meta["depth_unit_scale_factor"] = 1e-4
    (tmp_path / "transforms.json").write_text(json.dumps(meta))
    capture = read(tmp_path)
    np.testing.assert_array_equal(capture.frames[1].K, [[40, 0, 16], [0, 41, 12], [0, 0, 1]])
    np.testing.assert_array_equal(capture.frames[0].depth, s.depth_m(10000.0)[0])


def write_tum(root: Path, s: Scene) -> None:
    t0 = 1305031102.0
    rgb_lines, depth_lines, gt_lines = ["# color images"], ["# depth maps"], ["# timestamp tx ty tz qx qy qz qw"]
    quats = Rotation.from_matrix(s.poses[:, :3, :3]).as_quat()
    for i in range(s.n):
        t = t0 + i / 30
        write_png(root / "rgb" / f"{t:.6f}.png", s.rgb[i])
        write_depth(root / "depth" / f"{t + 0.008:.6f}.png", s.depth_raw[i])
        rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png")
        depth_lines.append(f"{t + 0.008:.6f} depth/{t + 0.008:.6f}.png")
        gt_lines.append(f"{t - 0.004:.4f} " + " ".join(f"{v:.17g}" for v in [*s.poses[i, :3, 3], *quats[i]]))
    # A colour frame with no depth within 0.02 s is skipped, like TUM's associate.py.
    write_png(root / "rgb" / "late.png", s.rgb[0])
    rgb_lines.append(f"{t0 + 5:.6f} rgb/late.png")
    for name, lines in (("rgb.txt", rgb_lines), ("depth.txt", depth_lines), ("groundtruth.txt", gt_lines)):
        (root / name).write_text("\n".join(lines) + "\n")
    (root / "calibration.txt").write_text(f"{s.K[0, 0]} {s.K[1, 1]} {s.K[0, 2]} {s.K[1, 2]}\n")


def test_tum_round_trip(tmp_path):
    s = Scene(2)
    write_tum(tmp_path, s)
    assert readers.detect_format(tmp_path) == "tum"
    assert_frames(read(tmp_path), s, 5000.0, atol=1e-12)


def test_tum_default_intrinsics_follow_the_sensor_name(tmp_path):
    from backend.capture.readers import tum

    root = tmp_path / "rgbd_dataset_freiburg3_office"
    root.mkdir()
    assert tum._intrinsics(root)[0, 0] == 535.4
    assert tum._intrinsics(tmp_path)[0, 0] == 517.3  # no sensor in the name: freiburg1


def write_seven_scenes(root: Path, s: Scene) -> Path:
    seq = root / "seq-01"
    for i in range(s.n):
        write_png(seq / f"frame-{i:06d}.color.png", s.rgb[i])
        write_depth(seq / f"frame-{i:06d}.depth.png", s.depth_raw[i])
        (seq / f"frame-{i:06d}.pose.txt").write_text(rows(s.poses[i]).replace(" ", "\t "))
    (root / "camera-intrinsics.txt").write_text(rows(s.K))
    return seq


def test_seven_scenes_and_3dmatch_round_trip(tmp_path):
    s = Scene(3)
    seq = write_seven_scenes(tmp_path, s)
    assert readers.detect_format(tmp_path) == "seven_scenes"
    assert_frames(read(tmp_path), s, 1000.0)
    assert_frames(read(seq), s, 1000.0)  # one sequence, intrinsics from the parent (3DMatch layout)

    # 7-Scenes: no intrinsics file means the Kinect default; 65535 means no reading.
    (tmp_path / "camera-intrinsics.txt").unlink()
    raw = s.depth_raw[0].copy()
    raw[5, 5] = 65535
    write_depth(seq / "frame-000000.depth.png", raw)
    parsed = readers.parse(seq, CaptureConfig())
    np.testing.assert_array_equal(parsed.frames[0].K, [[585, 0, 320], [0, 585, 240], [0, 0, 1]])
    (tmp_path / "camera-intrinsics.txt").write_text(rows(s.K))
    assert read(seq).frames[0].depth[5, 5] == 0


def write_replica(root: Path, s: Scene) -> Path:
    scene = root / "office0"
    s.depth_raw = (s.depth_raw.astype(np.float64) * 6.5535).astype(np.uint16)  # mm → Replica's 6553.5 per metre
    for i in range(s.n):
        write_png(scene / "results" / f"frame{i:06d}.jpg", s.rgb[i])
        write_depth(scene / "results" / f"depth{i:06d}.png", s.depth_raw[i])
    extra = np.tile(np.eye(4), (5, 1, 1))  # traj.txt may run past the rendered frames
    (scene / "traj.txt").write_text(rows(np.concatenate([s.poses, extra]).reshape(-1, 16)))
    cam = {"camera": {"w": W, "h": H, "fx": s.K[0, 0], "fy": s.K[1, 1], "cx": s.K[0, 2], "cy": s.K[1, 2],
                      "scale": 6553.5}}
    (root / "cam_params.json").write_text(json.dumps(cam))  # NICE-SLAM keeps it beside the scenes
    return scene


def test_replica_round_trip(tmp_path):
    s = Scene(4)
    scene = write_replica(tmp_path, s)
    assert readers.detect_format(scene) == "replica"
    jpegs = np.stack([decoded(scene / "results" / f"frame{i:06d}.jpg") for i in range(s.n)])
    assert_frames(read(scene), s, 6553.5, rgb=jpegs)


def write_open3d_log(root: Path, s: Scene) -> None:
    for i in range(s.n):
        write_png(root / "color" / f"{i:05d}.png", s.rgb[i])
        write_depth(root / "depth" / f"{i:05d}.png", s.depth_raw[i])
    (root / "camera.json").write_text(json.dumps({"width": W, "height": H,
                                                  "intrinsic_matrix": s.K.T.ravel().tolist()}))  # column-major
    (root / "trajectory.log").write_text("".join(f"{i} {i} {i + 1}\n" + rows(s.poses[i]) for i in range(s.n)))


def test_open3d_log_round_trip(tmp_path):
    s = Scene(5)
    write_open3d_log(tmp_path, s)
    assert readers.detect_format(tmp_path) == "open3d_log"
    assert_frames(read(tmp_path), s, 1000.0)


def write_scannet(root: Path, s: Scene) -> None:
    big = Scene(6, width=2 * W, height=2 * H).rgb  # ScanNet colour is larger than its depth
    K4 = np.eye(4)
    K4[:3, :3] = s.K
    (root / "intrinsic").mkdir(parents=True)
    (root / "intrinsic" / "intrinsic_depth.txt").write_text(rows(K4))
    (root / "intrinsic" / "intrinsic_color.txt").write_text(rows(np.diag([60.0, 56.0, 1.0, 1.0])))
    (root / "pose").mkdir()
    for i in range(s.n + 1):
        write_png(root / "color" / f"{i}.jpg", big[i % s.n])
        write_depth(root / "depth" / f"{i}.png", s.depth_raw[i % s.n])
        pose = np.full((4, 4), -np.inf) if i == s.n else s.poses[i]  # tracking failure: -inf pose, dropped
        (root / "pose" / f"{i}.txt").write_text(rows(pose))


def test_scannet_round_trip_resizes_colour_to_depth(tmp_path):
    s = Scene(6)
    write_scannet(tmp_path, s)
    assert readers.detect_format(tmp_path) == "scannet"
    expected = np.stack([cv2.resize(decoded(tmp_path / "color" / f"{i}.jpg"), (W, H), interpolation=cv2.INTER_AREA)
                         for i in range(s.n)])
    assert_frames(read(tmp_path), s, 1000.0, rgb=expected)


def write_video(path: Path, frames: np.ndarray, fps: float = 10.0) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (frames.shape[2], frames.shape[1]))
    assert writer.isOpened()
    for rgb in frames:
        writer.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    writer.release()


def decoded_video(path: Path) -> list[np.ndarray]:
    cap = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, img = cap.read()
        if not ok:
            return out
        out.append(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))


def write_stray(root: Path, s: Scene) -> None:
    video = Scene(7, width=2 * W, height=2 * H).rgb
    write_video(root / "rgb.mp4", video)
    K_video = scale_intrinsics(s.K, 2, 2)  # camera_matrix.csv describes the full-resolution video
    (root / "camera_matrix.csv").write_text("\n".join(",".join(f"{v:.17g}" for v in r) for r in K_video) + "\n")
    poses_arkit = s.poses @ GL_TO_CV  # ARKit camera axes on disk
    q = Rotation.from_matrix(poses_arkit[:, :3, :3]).as_quat()
    lines = ["timestamp, frame, x, y, z, qx, qy, qz, qw"]
    for i in range(s.n):
        lines.append(", ".join(f"{v:.17g}" for v in [0.1 * i, i, *poses_arkit[i, :3, 3], *q[i]]))
        write_depth(root / "depth" / f"{i:06d}.png", s.depth_raw[i])
        write_depth(root / "confidence" / f"{i:06d}.png", np.full((H, W), 2, np.uint8))
    (root / "odometry.csv").write_text("\n".join(lines) + "\n")


def test_stray_round_trip_at_depth_resolution(tmp_path):
    s = Scene(7)
    write_stray(tmp_path, s)
    low = np.zeros((H, W), np.uint8)
    low[:, :4] = 2
    write_depth(tmp_path / "confidence" / "000002.png", low)
    assert readers.detect_format(tmp_path) == "stray"
    expected = np.stack([cv2.resize(f, (W, H), interpolation=cv2.INTER_AREA)
                         for f in decoded_video(tmp_path / "rgb.mp4")])
    capture = read(tmp_path)
    for i, frame in enumerate(capture.frames):
        np.testing.assert_array_equal(frame.rgb, expected[i])
        np.testing.assert_allclose(frame.K, s.K, atol=1e-12)
        np.testing.assert_allclose(frame.T_world_cam, s.poses[i], atol=1e-12)
        want = s.depth_m(1000.0)[i]
        if i == 2:  # confidence < 2 drops the pixel
            want = np.where(low >= 2, want, 0)
        np.testing.assert_array_equal(frame.depth, want)
    kept = read(tmp_path, min_confidence=0).frames[2].depth
    np.testing.assert_array_equal(kept, s.depth_m(1000.0)[2])


def test_fire3d_round_trip_through_the_cli(tmp_path):
    s = Scene(8)
    capture = Capture(frames=[Frame(rgb=s.rgb[i], depth=s.depth_m(1000.0)[i], K=s.K, T_world_cam=s.poses[i])
                              for i in range(s.n)], up=np.array([0.0, 0.0, 1.0]))
    write_capture(capture, tmp_path / "in")
    out = tmp_path / "out"
    result = subprocess.run([sys.executable, "-m", "backend", "capture", str(tmp_path / "in"), "-o", str(out)],
                            cwd=Path(__file__).resolve().parent.parent, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert_frames(read(out), s, 1000.0)
    assert json.loads((out / "capture.json").read_text())["up"] == [0.0, 0.0, 1.0]


def test_image_folder_keyframes_drop_duplicates_and_blur(tmp_path):
    rng = np.random.default_rng(9)
    views = [cv2.resize(rng.integers(0, 256, (12, 16, 3), dtype=np.uint8), (64, 48), interpolation=cv2.INTER_NEAREST)
             for _ in range(5)]
    sequence = [views[0], views[0], views[1], cv2.GaussianBlur(views[2], (15, 15), 5), views[3], views[4]]
    for i, rgb in enumerate(sequence):
        write_png(tmp_path / "photos" / f"IMG_{i:04d}.png", rgb)
    assert readers.detect_format(tmp_path / "photos") == "images"
    capture = read(tmp_path / "photos")
    assert [Path(f.name).name for f in capture.frames] == ["IMG_0000.png", "IMG_0002.png", "IMG_0004.png",
                                                           "IMG_0005.png"]
    np.testing.assert_array_equal(capture.frames[1].rgb, views[1])
    assert capture.frames[0].K is None and capture.frames[0].depth is None
    assert len(read(tmp_path / "photos", max_frames=2).frames) == 2


def test_select_keyframes_caps_evenly():
    thumbs = [np.full((8, 8), 0.0) + 20 * i + np.eye(8) * 50 for i in range(10)]
    assert select_keyframes(thumbs, max_frames=4) == [0, 3, 6, 9]


def test_video_is_read_and_subsampled_and_a_short_one_refused_by_the_cli(tmp_path):
    rng = np.random.default_rng(10)
    frames = np.stack([cv2.resize(rng.integers(0, 256, (6, 8, 3), dtype=np.uint8), (64, 48),
                                  interpolation=cv2.INTER_NEAREST) for _ in range(4)])
    frames = np.repeat(frames, 3, axis=0)  # each view held for 3 frames: near-duplicates
    write_video(tmp_path / "clip.mp4", frames)
    assert readers.detect_format(tmp_path / "clip.mp4") == "video"
    capture = read(tmp_path / "clip.mp4")
    assert len(capture.frames) == 4
    decoded_frames = decoded_video(tmp_path / "clip.mp4")
    for frame, index in zip(capture.frames, (0, 3, 6, 9)):
        np.testing.assert_array_equal(frame.rgb, decoded_frames[index])
    out = tmp_path / "out"
    result = subprocess.run([sys.executable, "-m", "backend", "capture", str(tmp_path / "clip.mp4"), "-o", str(out)],
                            cwd=Path(__file__).resolve().parent.parent, capture_output=True, text=True)
    assert result.returncode == 2
    assert "only 4 usable keyframes" in result.stderr and "walk sideways" in result.stderr
    assert not out.exists()


@pytest.mark.parametrize("forced", ["open3d_log", "images"])
def test_format_can_be_forced(tmp_path, forced):
    s = Scene(11)
    write_open3d_log(tmp_path, s)
    (tmp_path / "color" / "capture.json").write_text("{}")  # would not be detected as anything else
    capture = read(tmp_path / "color" if forced == "images" else tmp_path, format=forced)
    assert capture.source_format == forced


# ---- fuzzing every format's text files: a Fire3DError or a valid capture, never another exception ---------

FORMAT_TEXT_FILES = {
    "nerfstudio": (write_nerfstudio, ["transforms.json"]),
    "tum": (write_tum, ["rgb.txt", "depth.txt", "groundtruth.txt", "calibration.txt"]),
    "seven_scenes": (write_seven_scenes, ["seq-01/frame-000001.pose.txt", "camera-intrinsics.txt"]),
    "replica": (write_replica, ["office0/traj.txt", "cam_params.json"]),
    "open3d_log": (write_open3d_log, ["trajectory.log", "camera.json"]),
    "scannet": (write_scannet, ["pose/1.txt", "intrinsic/intrinsic_depth.txt"]),
    "stray": (write_stray, ["odometry.csv", "camera_matrix.csv"]),
}
DAMAGE_CHARS = "0123456789.-+eE ,[]{}\":naNinf\n\tabc"


def damage_text(text: str, rng: np.random.Generator) -> str:
    """Truncate at a random line, put a NaN or a word in place of a number, or overwrite a few characters."""
    kind = int(rng.integers(3))
    if kind == 0:
        lines = text.splitlines(keepends=True)
        cut = int(rng.integers(0, len(lines)))
        return "".join(lines[:cut]) + lines[cut][: int(rng.integers(0, max(1, len(lines[cut]))))]
    if kind == 1:
        numbers = list(re.finditer(r"-?\d+\.?\d*(e[-+]?\d+)?", text))
        m = numbers[int(rng.integers(len(numbers)))]
        return text[: m.start()] + str(rng.choice(["nan", "NaN", "inf", "-inf", "x", ""])) + text[m.end():]
    chars = list(text)
    for pos in rng.integers(0, len(chars), 3):
        chars[pos] = DAMAGE_CHARS[int(rng.integers(len(DAMAGE_CHARS)))]
    return "".join(chars)


@pytest.mark.parametrize("fmt", sorted(FORMAT_TEXT_FILES))
def test_fuzz_format_text_files(tmp_path, fmt):
    write, files = FORMAT_TEXT_FILES[fmt]
    write(tmp_path, Scene(12))
    input_dir = tmp_path / "office0" if fmt == "replica" else tmp_path
    originals = {name: (tmp_path / name).read_text() for name in files}
    rng = np.random.default_rng(sum(map(ord, fmt)))
    refused = 0
    for trial in range(24):
        name = files[trial % len(files)]
        (tmp_path / name).write_text(damage_text(originals[name], rng))
        try:
            read(input_dir, format=fmt)
        except Fire3DError:
            refused += 1
        (tmp_path / name).write_text(originals[name])
    assert refused >= 6  # NaNs, truncation and broken structure are caught, not just tolerated


def test_writer_keeps_far_depth_that_would_overflow_the_source_scale(tmp_path):
    depth = np.full((H, W), 8.0, np.float32)  # 8 m at a 0.1 mm source scale would overflow 16 bits
    capture = Capture(frames=[Frame(rgb=np.zeros((H, W, 3), np.uint8), depth=depth, K=Scene().K,
                                    T_world_cam=np.eye(4))], depth_scale=10000.0)
    write_capture(capture, tmp_path / "out")
    np.testing.assert_array_equal(read(tmp_path / "out").frames[0].depth, depth)

"""Phone LiDAR apps (Record3D, Polycam, 3D Scanner App): each test writes a rendered room in the app's
documented export layout (ARKit world and camera axes, depth smaller than colour, the app's depth and
confidence encodings) and checks what the reader makes of it: the poses, K at the depth resolution, the
depth and its confidence mask, and that neighbouring frames' back-projected depth agrees within 2 cm."""

import json
import subprocess
import sys
import zipfile
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from raycast_room import RaycastRoom, circle_poses, room_boxes
from scipy.spatial.transform import Rotation

from backend.capture import CaptureConfig, read_capture, readers
from backend.capture.observations import backproject
from backend.capture.source import scale_intrinsics
from backend.errors import Fire3DError

lzfse = pytest.importorskip("lzfse")
OpenEXR = pytest.importorskip("OpenEXR")

GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])
Z_UP_TO_ARKIT = np.array([[1.0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]])
"""ARKit's world is +Y up: (x, y, z) with +Z up maps to (x, z, -y)."""
DEPTH_W, DEPTH_H = 128, 96
COLOR_W, COLOR_H = 256, 192
N_FRAMES = 4
LOW_PATCH = (slice(10, 30), slice(20, 60))
"""Frame 1 has low LiDAR confidence here."""


class Recording:
    """A rendered room seen by a phone: colour at twice the LiDAR's resolution, exact depth, OpenCV poses."""

    def __init__(self):
        self.room = RaycastRoom(room_boxes())
        self.K_color = np.array([[0.8 * COLOR_W, 0, COLOR_W / 2 - 0.5], [0, 0.8 * COLOR_W, COLOR_H / 2 - 0.5],
                                 [0, 0, 1.0]])
        self.K_depth = scale_intrinsics(self.K_color, DEPTH_W / COLOR_W, DEPTH_H / COLOR_H)
        self.poses = np.stack(circle_poses(24)[:N_FRAMES])  # 15 degrees apart: neighbours overlap
        self.rgb = [self.room.render(T, self.K_color, COLOR_W, COLOR_H).rgb for T in self.poses]
        self.depth = [self.room.render(T, self.K_depth, DEPTH_W, DEPTH_H).depth for T in self.poses]
        self.confidence = [np.full((DEPTH_H, DEPTH_W), 2, np.uint8) for _ in self.poses]
        self.confidence[1][LOW_PATCH] = 0

    def arkit_poses(self) -> np.ndarray:
        """Camera-to-world as ARKit stores it: +Y-up world, camera x right, y up, z backward."""
        return Z_UP_TO_ARKIT @ self.poses @ GL_TO_CV

    def depth_mm(self, i: int) -> np.ndarray:
        return np.round(self.depth[i] * 1000).astype(np.uint16)


@pytest.fixture(scope="module")
def recording() -> Recording:
    return Recording()


def write_jpg(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def write_png(path: Path, image: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), image)


def jpg_bytes(rgb: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    assert ok
    return data.tobytes()


def record3d_metadata(rec: Recording) -> dict:
    T = rec.arkit_poses()
    q = Rotation.from_matrix(T[:, :3, :3]).as_quat()  # (qx, qy, qz, qw)
    return {"w": COLOR_W, "h": COLOR_H, "dw": DEPTH_W, "dh": DEPTH_H, "fps": 60, "cameraType": 0,
            "K": rec.K_color.T.ravel().tolist(),  # column-major, as Record3D writes it
            "initPose": [0, 0, 0, 1, 0, 0, 0],
            "poses": [[*q[i], *T[i, :3, 3]] for i in range(N_FRAMES)]}


def write_r3d(path: Path, rec: Recording) -> Path:
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("metadata", json.dumps(record3d_metadata(rec)))
        archive.writestr("icon", jpg_bytes(rec.rgb[0]))
        for i in range(N_FRAMES):
            archive.writestr(f"rgbd/{i}.jpg", jpg_bytes(rec.rgb[i]))
            archive.writestr(f"rgbd/{i}.depth", lzfse.compress(rec.depth[i].astype(np.float32).tobytes()))
            archive.writestr(f"rgbd/{i}.conf", lzfse.compress(rec.confidence[i].tobytes()))
    return path


def write_r3d_unzipped(root: Path, rec: Recording) -> Path:
    with zipfile.ZipFile(write_r3d(root.parent / "tmp.r3d", rec)) as archive:
        archive.extractall(root)
    return root


def write_record3d_exr(root: Path, rec: Recording) -> Path:
    root.mkdir(parents=True)
    (root / "metadata.json").write_text(json.dumps(record3d_metadata(rec)))
    for i in range(N_FRAMES):
        write_jpg(root / "rgb" / f"{i}.jpg", rec.rgb[i])
        exr = OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                           {"R": rec.depth[i].astype(np.float32)})  # metres in the red channel only
        (root / "depth").mkdir(exist_ok=True)
        exr.write(str(root / "depth" / f"{i}.exr"))
    return root


def write_record3d_exr_flat(root: Path, rec: Recording) -> Path:
    """The EXR export with frames side by side next to metadata.json."""
    write_record3d_exr(root, rec)
    for sub in ("rgb", "depth"):
        for p in (root / sub).iterdir():
            p.rename(root / p.name)
        (root / sub).rmdir()
    return root


def write_polycam(root: Path, rec: Recording) -> Path:
    k = root / "keyframes"
    T = rec.arkit_poses()
    for i in range(N_FRAMES):
        stamp = 638443502 + 33333 * i
        camera = {"width": COLOR_W, "height": COLOR_H, "timestamp": stamp, "blur_score": 115.0 + i,
                  "fx": rec.K_color[0, 0], "fy": rec.K_color[1, 1], "cx": rec.K_color[0, 2],
                  "cy": rec.K_color[1, 2], "manual_keyframe": False, "neighbors": []}
        camera.update({f"t_{r}{c}": T[i, r, c] for r in range(3) for c in range(4)})
        drifted = dict(camera, t_03=camera["t_03"] + 0.3)  # ARKit's unoptimised pose: must not be used
        for folder, cam in (("corrected_cameras", camera), ("cameras", drifted)):
            (k / folder).mkdir(parents=True, exist_ok=True)
            (k / folder / f"{stamp}.json").write_text(json.dumps(cam))
        write_jpg(k / "corrected_images" / f"{stamp}.jpg", rec.rgb[i])
        write_jpg(k / "images" / f"{stamp}.jpg", rec.rgb[i][::-1])
        write_png(k / "depth" / f"{stamp}.png", rec.depth_mm(i))
        write_png(k / "confidence" / f"{stamp}.png", (rec.confidence[i] * 127.5).astype(np.uint8))  # 0/127/255
    (root / "mesh_info.json").write_text("{}")
    return root


def write_scanner3d(root: Path, rec: Recording) -> Path:
    root.mkdir(parents=True)
    T = rec.arkit_poses()
    for i in range(N_FRAMES):
        frame = {"intrinsics": rec.K_color.ravel().tolist(), "cameraPoseARFrame": T[i].ravel().tolist(),
                 "time": 1234.5 + i / 60, "frame_index": i, "averageAngularVelocity": 0.1,
                 "averageVelocity": 0.2, "exposureDuration": 0.01, "motionQuality": 0.9,
                 "projectionMatrix": np.eye(4).ravel().tolist()}
        (root / f"frame_{i:05d}.json").write_text(json.dumps(frame))
        write_jpg(root / f"frame_{i:05d}.jpg", rec.rgb[i])
        write_png(root / f"depth_{i:05d}.png", rec.depth_mm(i))
        write_png(root / f"conf_{i:05d}.png", rec.confidence[i])
    (root / "info.json").write_text(json.dumps({"title": "room", "userOBJ": "export.obj"}))
    return root


APPS = {
    # name: (writer, input path under tmp, reader, depth encoding is millimetres, has confidence)
    "r3d": (write_r3d, "room.r3d", "record3d", False, True),
    "r3d_unzipped": (write_r3d_unzipped, "room_r3d", "record3d", False, True),
    "record3d_exr": (write_record3d_exr, "room_exr", "record3d", False, False),
    "record3d_exr_flat": (write_record3d_exr_flat, "room_exr_flat", "record3d", False, False),
    "polycam": (write_polycam, "polycam_raw", "polycam", True, True),
    "scanner3d": (write_scanner3d, "scanner_all_data", "scanner3d", True, True),
}


def read(path: Path, **options):
    return read_capture(path, CaptureConfig(**{"level": False, "max_frames": 0, **options}))


def neighbour_agreement(capture) -> list[float]:
    """For each pair of neighbouring frames: the 90th percentile of |z - z'| (m), where z is the depth
    at which frame i+1 should see a point back-projected from frame i and z' is the depth frame i+1
    measured there (bilinear, away from depth edges)."""
    out = []
    for a, b in zip(capture.frames, capture.frames[1:]):
        pa, _, _ = backproject(a)
        cam = (pa - b.T_world_cam[:3, 3]) @ b.T_world_cam[:3, :3]
        z = np.maximum(cam[:, 2], 1e-6)
        u = cam[:, 0] / z * b.K[0, 0] + b.K[0, 2]
        v = cam[:, 1] / z * b.K[1, 1] + b.K[1, 2]
        inside = (cam[:, 2] > 0) & (u >= 0) & (u < b.width - 1) & (v >= 0) & (v < b.height - 1)
        u, v, z = u[inside], v[inside], z[inside]
        u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
        fu, fv = u - u0, v - v0
        corners = np.stack([b.depth[v0, u0], b.depth[v0, u0 + 1], b.depth[v0 + 1, u0], b.depth[v0 + 1, u0 + 1]])
        smooth = (corners.min(0) > 0) & (corners.max(0) - corners.min(0) < 0.1)
        seen = ((1 - fu) * (1 - fv) * corners[0] + fu * (1 - fv) * corners[1] + (1 - fu) * fv * corners[2]
                + fu * fv * corners[3])
        visible = smooth & (seen > z - 0.05)  # not hidden behind something nearer in frame i+1
        out.append(float(np.percentile(np.abs(seen - z)[visible], 90)))
    return out


@pytest.mark.parametrize("app", sorted(APPS))
def test_app_export_round_trips_at_depth_resolution(tmp_path, recording, app):
    write, name, reader, millimetres, has_confidence = APPS[app]
    path = write(tmp_path / name, recording)
    assert readers.detect_format(path) == reader
    capture = read(path)
    assert capture.source_format == reader and len(capture.frames) == N_FRAMES
    world_from_arkit = np.linalg.inv(Z_UP_TO_ARKIT)
    for i, frame in enumerate(capture.frames):
        assert (frame.width, frame.height) == (DEPTH_W, DEPTH_H)
        np.testing.assert_allclose(frame.K, recording.K_depth, atol=1e-9)
        np.testing.assert_allclose(world_from_arkit @ frame.T_world_cam, recording.poses[i], atol=1e-6)
        want = recording.depth_mm(i) / np.float32(1000) if millimetres else recording.depth[i]
        if i == 1 and has_confidence:
            want = want.copy()
            want[LOW_PATCH] = 0  # low confidence dropped at the default --min-confidence 2
        np.testing.assert_allclose(frame.depth, want, atol=1e-6)
        # Colour is the app's JPEG resampled to the depth size: close to the rendered room's colours.
        expected = cv2.resize(recording.rgb[i], (DEPTH_W, DEPTH_H), interpolation=cv2.INTER_AREA)
        assert np.abs(frame.rgb.astype(int) - expected).mean() < 4
    agreement = neighbour_agreement(capture)
    assert max(agreement) < 0.02, agreement
    # The measure has teeth: keeping ARKit's camera axes (no flip to OpenCV) tears the frames apart.
    unflipped = replace(capture, frames=[replace(f, T_world_cam=f.T_world_cam @ GL_TO_CV) for f in capture.frames])
    assert min(neighbour_agreement(unflipped)) > 0.1
    points, _, _ = backproject(capture.frames[0])
    on_surface = recording.room.distance(points @ world_from_arkit[:3, :3].T)
    assert np.percentile(on_surface, 99) < 0.01  # every wall lands where it is: no sliding
    if has_confidence:
        full = recording.depth_mm(1) / np.float32(1000) if millimetres else recording.depth[1]
        kept = read(path, min_confidence=0).frames[1].depth
        np.testing.assert_allclose(kept[LOW_PATCH], full[LOW_PATCH], atol=1e-6)


def test_r3d_through_the_cli_gives_capture_v1(tmp_path, recording, repo_root):
    path = write_r3d(tmp_path / "room.r3d", recording)
    out = tmp_path / "capture"
    result = subprocess.run([sys.executable, "-m", "backend", "capture", str(path), "-o", str(out)],
                            cwd=repo_root, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    again = read(out)
    assert json.loads((out / "capture.json").read_text())["format"] == "fire3d-capture"
    assert max(neighbour_agreement(again)) < 0.02


def test_r3d_without_lzfse_names_the_package(tmp_path, recording, monkeypatch):
    path = write_r3d(tmp_path / "room.r3d", recording)
    monkeypatch.setitem(sys.modules, "lzfse", None)  # as if it were not installed
    with pytest.raises(Fire3DError, match="lzfse"):
        read(path)


def test_r3d_damage_is_a_clear_error(tmp_path, recording):
    path = write_r3d(tmp_path / "room.r3d", recording)
    data = path.read_bytes()
    (tmp_path / "cut.r3d").write_bytes(data[: len(data) // 3])
    with pytest.raises(Fire3DError, match="cut.r3d"):
        read(tmp_path / "cut.r3d")
    metadata = record3d_metadata(recording)
    metadata["dw"] = 100  # depth buffers no longer match the stated size
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(tmp_path / "bad.r3d", "w") as dst:
        for item in src.namelist():
            dst.writestr(item, json.dumps(metadata) if item == "metadata" else src.read(item))
    with pytest.raises(Fire3DError, match=r"bad.r3d:rgbd/0.depth.*re-export"):
        read(tmp_path / "bad.r3d")


def test_polycam_without_corrected_poses_uses_arkit_cameras(tmp_path, recording):
    root = write_polycam(tmp_path / "raw", recording)
    for folder in ("corrected_cameras", "corrected_images"):
        for p in (root / "keyframes" / folder).iterdir():
            p.unlink()
        (root / "keyframes" / folder).rmdir()
    capture = read(root)
    shift = np.linalg.inv(Z_UP_TO_ARKIT) @ capture.frames[0].T_world_cam
    np.testing.assert_allclose(shift[0, 3] - recording.poses[0][0, 3], 0.3, atol=1e-6)


def test_scanner3d_missing_pose_key_names_the_file(tmp_path, recording):
    root = write_scanner3d(tmp_path / "scan", recording)
    frame = json.loads((root / "frame_00002.json").read_text())
    del frame["cameraPoseARFrame"]
    (root / "frame_00002.json").write_text(json.dumps(frame))
    with pytest.raises(Fire3DError, match="frame_00002.json 'cameraPoseARFrame'"):
        read(root)


@pytest.mark.parametrize("app,text_file", [("record3d_exr", "metadata.json"),
                                           ("polycam", "keyframes/corrected_cameras/638476835.json"),
                                           ("scanner3d", "frame_00001.json")])
def test_fuzz_app_text_files(tmp_path, recording, app, text_file):
    """Damaged metadata gives a Fire3DError naming a file or a valid capture, never another exception."""
    write, name, *_ = APPS[app]
    path = write(tmp_path / name, recording)
    target = path / text_file
    original = target.read_text()
    rng = np.random.default_rng(len(text_file))
    refused = 0
    for trial in range(12):
        chars = list(original)
        if trial % 2:
            chars = chars[: int(rng.integers(1, len(chars)))]  # truncated
        else:
            for pos in rng.integers(0, len(chars), 3):
                chars[pos] = "x[}\"-0."[int(rng.integers(7))]
        target.write_text("".join(chars))
        try:
            read(path)
        except Fire3DError as exc:
            refused += 1
            assert str(path) in str(exc) or name in str(exc)
    assert refused >= 6

"""A Movie Clip's solved camera, made by Blender's own solver in real bpy, written for the backend.

The clip is an image sequence; its tracks are the projections of known 3D points through known
OpenCV cameras (with an off-centre principal point), so Blender's libmv solve is real and the
truth is known. The written track must reproduce every marker from the solved bundles in
OpenCV pixels, follow the true camera path, and carry the metric scale once Set Scale is used.
"""

import json
import time

import numpy as np
import pytest
from conftest import misbehaving_backend
from test_extension import make_job

bpy = pytest.importorskip("bpy")

W, H, FOCAL, FRAMES = 192, 144, 150.0, 30
K_TRUE = np.array([[FOCAL, 0, (W - 1) / 2 + 3], [0, FOCAL, (H - 1) / 2 - 2], [0, 0, 1]])


def _look(eye, target) -> np.ndarray:
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    T[:3, 3] = eye
    return T


def _umeyama(a: np.ndarray, b: np.ndarray):
    ma, mb = a.mean(0), b.mean(0)
    U, S, Vt = np.linalg.svd((b - mb).T @ (a - ma) / len(a))
    D = np.diag([1, 1, np.sign(np.linalg.det(U @ Vt))])
    R = U @ D @ Vt
    s = (S * np.diag(D)).sum() / ((a - ma) ** 2).sum() * len(a)
    return s, R, mb - s * R @ ma


def _clip_editor(clip):
    """A window, Clip Editor area, its main region and space showing ``clip`` (for the clip operators)."""
    windows = bpy.context.window_manager.windows
    if not windows:
        pytest.skip("this bpy has no window, so the Movie Clip Editor's solver cannot run")
    window = windows[0]
    area = max(window.screen.areas, key=lambda a: a.width * a.height)
    area.type = "CLIP_EDITOR"
    space = next(s for s in area.spaces if s.type == "CLIP_EDITOR")
    space.clip = clip
    region = next(r for r in area.regions if r.type == "WINDOW")
    return {"window": window, "area": area, "region": region, "space_data": space}


def _distort(x: np.ndarray, y: np.ndarray, k1: float, k2: float = 0.0, k3: float = 0.0):
    """OpenCV's radial model on normalised image coordinates."""
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2 ** 2 + k3 * r2 ** 3
    return x * radial, y * radial


def _project(K: np.ndarray, c: np.ndarray, k1: float = 0.0, k2: float = 0.0, k3: float = 0.0):
    x, y = _distort(c[0] / c[2], c[1] / c[2], k1, k2, k3)
    return K[0, 0] * x + K[0, 2], K[1, 1] * y + K[1, 2]


@pytest.fixture(params=[0.0, -0.15], ids=["pinhole", "barrel"])
def solved_clip(bpy_scene, tmp_path, request):
    """(clip, true OpenCV poses, true points) with the camera solved by Blender from exact markers
    (projected through OpenCV's radial distortion k1 = the parameter, given to the tracking camera)."""
    k1 = request.param
    frames = tmp_path / "plate"
    frames.mkdir()
    image = bpy.data.images.new("plate", W, H)
    image.pixels = np.full(W * H * 4, 0.5, np.float32)
    for i in range(FRAMES):
        image.filepath_raw = str(frames / f"{i + 1:04d}.png")
        image.file_format = "PNG"
        image.save()
    bpy.data.images.remove(image)
    clip = bpy.data.movieclips.load(str(frames / "0001.png"))
    rng = np.random.default_rng(0)
    points = rng.uniform([-2, 2, -1], [2, 5, 1.5], (150, 3))
    poses = [_look(np.array([-1 + 2 * t, 0.0, 0.2 * np.sin(3 * t)]), np.array([0.3 * t, 3.5, 0.0]))
             for t in np.linspace(0, 1, FRAMES)]
    camera = clip.tracking.camera
    camera.focal_length_pixels = FOCAL
    camera.principal_point_pixels = (K_TRUE[0, 2] + 0.5, H - K_TRUE[1, 2] - 0.5)  # Blender: from bottom-left
    camera.distortion_model = "POLYNOMIAL"
    camera.k1, camera.k2, camera.k3 = k1, 0.0, 0.0
    for j, X in enumerate(points):
        track = clip.tracking.tracks.new(name=f"p{j}", frame=1)
        for i, T in enumerate(poses):
            c = np.linalg.inv(T)[:3] @ np.append(X, 1)
            u, v = _project(K_TRUE, c, k1)
            if c[2] > 0.1 and 5 < u < W - 5 and 5 < v < H - 5:
                track.markers.insert_frame(i + 1, co=((u + 0.5) / W, (H - v - 0.5) / H))
    clip.tracking.settings.use_keyframe_selection = False
    clip.tracking.settings.refine_intrinsics_focal_length = False
    clip.tracking.settings.refine_intrinsics_radial_distortion = False
    tracking_object = clip.tracking.objects.active
    tracking_object.keyframe_a, tracking_object.keyframe_b = 1, 15
    with bpy.context.temp_override(**_clip_editor(clip)):
        assert bpy.ops.clip.solve_camera() == {"FINISHED"}
    assert clip.tracking.reconstruction.is_valid and len(clip.tracking.reconstruction.cameras) == FRAMES
    yield clip, poses, points
    bpy.data.movieclips.remove(clip)


def _centres(track) -> np.ndarray:
    return np.stack([np.array(f["T_world_cam"])[:3, 3] for f in track["frames"]])


def test_a_solved_clip_reprojects_its_markers_through_the_written_opencv_cameras(extension, solved_clip):
    from fire3d_blender import camera_track

    clip, poses, _ = solved_clip
    track = camera_track.camera_track(clip, bpy.context.scene)
    K = np.array(track["K"])
    np.testing.assert_allclose(K, K_TRUE, atol=1e-4)
    assert (track["width"], track["height"]) == (W, H) and track["distortion"]["model"] == "polynomial"
    k1 = clip.tracking.camera.k1
    assert track["distortion"]["k1"] == pytest.approx(k1)
    assert [f["frame"] for f in track["frames"]] == list(range(FRAMES))  # clip frame 1 is input frame 0
    assert track["scale_is_metric"] is False  # nobody set a scale: the solve's units are arbitrary
    errors = []
    for t in clip.tracking.tracks:
        if not t.has_bundle:
            continue
        for entry in track["frames"]:
            marker = t.markers.find_frame(entry["frame"] + 1)
            if marker is None:
                continue
            c = np.linalg.inv(np.array(entry["T_world_cam"]))[:3] @ np.append(np.array(t.bundle), 1)
            assert c[2] > 0  # in front of the camera, along OpenCV's +z
            u, v = _project(K, c, track["distortion"]["k1"])  # Blender's polynomial lens is OpenCV's radial one
            errors.append(np.hypot(u - (marker.co[0] * W - 0.5), v - (H - marker.co[1] * H - 0.5)))
    assert len(errors) > 1000 and max(errors) < 0.01
    # The path is the true one up to the solve's own similarity.
    truth = np.stack([T[:3, 3] for T in poses])
    s, R, t = _umeyama(_centres(track), truth)
    assert np.abs((s * (R @ _centres(track).T)).T + t - truth).max() < 1e-3


def test_set_scale_makes_the_track_metric(extension, solved_clip):
    from fire3d_blender import camera_track

    clip, poses, points = solved_clip
    scene = bpy.context.scene
    camera = bpy.data.objects.new("tracked camera", bpy.data.cameras.new("tracked camera"))
    scene.collection.objects.link(camera)
    solver = camera.constraints.new("CAMERA_SOLVER")
    solver.use_active_clip = False
    solver.clip = clip
    scene.camera = camera
    bundled = [t for t in clip.tracking.tracks if t.has_bundle]
    for t in clip.tracking.tracks:
        t.select = False
    a, b = bundled[0], bundled[-1]
    a.select = b.select = True
    metres = float(np.linalg.norm(points[int(a.name[1:])] - points[int(b.name[1:])]))
    with bpy.context.temp_override(**_clip_editor(clip)):
        assert bpy.ops.clip.set_scale(distance=metres) == {"FINISHED"}
    track = camera_track.camera_track(clip, scene)
    assert track["scale_is_metric"] is True
    s, _, _ = _umeyama(_centres(track), np.stack([T[:3, 3] for T in poses]))
    assert s == pytest.approx(1.0, abs=1e-3)  # metres, as the truth
    # The written cameras are where Blender's constraint puts the camera (frame 10 shows clip frame 10).
    scene.frame_set(10)
    world = np.array(camera.matrix_world)
    T = np.array(track["frames"][9]["T_world_cam"])
    np.testing.assert_allclose(world[:3, 3], T[:3, 3], atol=1e-4)
    np.testing.assert_allclose(-world[:3, 2] / np.linalg.norm(world[:3, 2]), T[:3, 2], atol=1e-4)
    bpy.data.objects.remove(camera)


RECORDER = """
request = json.loads(sys.stdin.readline())
path = request['options'].get('camera_track')
record = {'options': request['options'], 'track': json.load(open(path)) if path else None}
open(os.environ['FIRE3D_RECORD'], 'w').write(json.dumps(record))
print(json.dumps({'id': request['id'], 'event': 'error', 'code': 'bad_input', 'message': 'recorded'}), flush=True)
time.sleep(600)
"""


def test_reconstructing_a_solved_movie_clip_sends_its_track_and_leaves_nothing_on_failure(
        extension, bpy_scene, solved_clip, tmp_path, monkeypatch):
    clip, _, _ = solved_clip
    record = tmp_path / "record.json"
    monkeypatch.setenv("FIRE3D_RECORD", str(record))
    backend = misbehaving_backend(tmp_path, "recorder", RECORDER)
    props = bpy_scene.fire3d
    props.source, props.movie_clip = "MOVIECLIP", clip
    try:
        assert props.clip_path() == str(tmp_path / "plate")  # an image-sequence clip is its folder
        job = make_job(extension, bpy_scene, props.clip_path(), backend, job_folder=str(tmp_path / "jobs"))
        job.start()
        deadline = time.monotonic() + 30
        while not job.step(timeout_s=0.2):
            assert time.monotonic() < deadline
    finally:
        props.source, props.movie_clip = "FILE", None
    assert job.error == "recorded"
    sent = json.loads(record.read_text())
    assert sent["options"]["camera_track"].endswith(".camera_track.json")
    assert len(sent["track"]["frames"]) == FRAMES
    np.testing.assert_allclose(sent["track"]["K"], K_TRUE, atol=1e-4)
    assert not list((tmp_path / "jobs").iterdir())  # the failed job took its track file with it


def _solve_tracked_room(folder):
    """The tracked-room plate as a Movie Clip, solved by Blender from its markers and scaled with Set Scale."""
    markers = json.loads((folder / "markers.json").read_text())
    K = np.array(markers["K"])
    clip = bpy.data.movieclips.load(str(folder / "plate" / "0001.png"))
    camera = clip.tracking.camera
    camera.focal_length_pixels = K[0, 0]
    camera.principal_point_pixels = (K[0, 2] + 0.5, H - K[1, 2] - 0.5)
    camera.k1 = camera.k2 = camera.k3 = 0.0
    tracks = {}
    for j, frame, u, v in markers["observations"]:
        if j not in tracks:
            tracks[j] = clip.tracking.tracks.new(name=f"p{j}", frame=frame + 1)
        tracks[j].markers.insert_frame(frame + 1, co=((u + 0.5) / W, (H - v - 0.5) / H))
    settings = clip.tracking.settings
    settings.use_keyframe_selection = True
    settings.refine_intrinsics_focal_length = False
    editor = _clip_editor(clip)
    with bpy.context.temp_override(**editor):
        assert bpy.ops.clip.solve_camera() == {"FINISHED"}
    scene = bpy.context.scene
    solver_camera = bpy.data.objects.new("tracked camera", bpy.data.cameras.new("tracked camera"))
    scene.collection.objects.link(solver_camera)
    solver = solver_camera.constraints.new("CAMERA_SOLVER")
    solver.use_active_clip, solver.clip = False, clip
    scene.camera = solver_camera
    bundled = [t for t in clip.tracking.tracks if t.has_bundle]
    points = np.array(markers["points"])
    a, b = max(((s, t) for s in bundled[:40] for t in bundled[-40:]),
               key=lambda st: np.linalg.norm(points[int(st[0].name[1:])] - points[int(st[1].name[1:])]))
    for t in clip.tracking.tracks:
        t.select = t in (a, b)
    with bpy.context.temp_override(**editor):
        metres = float(np.linalg.norm(points[int(a.name[1:])] - points[int(b.name[1:])]))
        assert bpy.ops.clip.set_scale(distance=metres) == {"FINISHED"}
    return clip


@pytest.mark.slow
def test_a_room_solved_in_blender_reconstructs_with_its_camera_and_scale(extension, bpy_scene, tmp_path):
    """The whole way: Blender solves the plate, the real backend reconstructs the room with that camera
    (no structure from motion), and the scene comes back with the camera path on the true one, in metres."""
    from conftest import run_backend_helper

    result = run_backend_helper("tracked-room", str(tmp_path / "tracked"))
    assert result.returncode == 0, result.stderr
    clip = _solve_tracked_room(tmp_path / "tracked")
    props = bpy_scene.fire3d
    props.source, props.movie_clip = "MOVIECLIP", clip
    try:
        backend_python = extension.fire3d_blender.backend_client.default_backend_python()
        job = make_job(extension, bpy_scene, props.clip_path(), backend_python, job_folder=str(tmp_path / "jobs"))
        job.start()
        job.run_blocking()
    finally:
        props.source, props.movie_clip = "FILE", None
    assert job.error == "", job.error
    assert props.last_objects >= 3
    scores = run_backend_helper("score-cameras", str(tmp_path / "tracked" / "room"), props.last_scene)
    assert scores.returncode == 0, scores.stderr
    scores = json.loads(scores.stdout)
    assert scores["estimated"]["poses"] == "blender_track" and scores["estimated"]["scale"]["source"] == "tracking"
    print(f"Blender-solved room: ATE {scores['ate_cm']:.2f} cm, scale error {scores['scale_error_pct']:.2f} %, "
          f"{scores['frames']} frames, {props.last_objects} objects, timings {props.last_timings}")
    assert scores["ate_cm"] < 2.0 and scores["scale_error_pct"] < 2.0, scores
    assert job.track_file is not None and job.track_file.is_file()
    bpy.data.movieclips.remove(clip)

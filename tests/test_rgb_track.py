"""A camera solved in Blender (camera_track.json) used instead of structure from motion.

The track is made from a synthetic room's true poses, moved into another world frame (as an
unlevelled Blender solve is), and the room is given as an mp4 video, as a Movie Clip is: the
capture must come back levelled, with the track's poses, its metric scale, and stereo depth
that matches the truth. Bad tracks are refused with a message naming the file.
"""

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
from test_rgb import REPO

from backend.cli import main

TILT = 1.1
"""The track's world is the true world turned by this many radians about x (Blender before Set Floor)."""


def _track_world() -> np.ndarray:
    G = np.eye(4)
    c, s = np.cos(TILT), np.sin(TILT)
    G[:3, :3] = [[1, 0, 0], [0, c, -s], [0, s, c]]
    G[:3, 3] = [0.3, -1.0, 2.0]
    return G


def write_track(path, frames, K, width, height, scale=1.0, metric=True, **extra):
    G = _track_world()
    entries = []
    for index, T in frames:
        T = G @ T
        T[:3, 3] *= scale
        entries.append({"frame": index, "T_world_cam": T.tolist()})
    track = {"width": width, "height": height, "K": np.asarray(K).tolist(),
             "distortion": {"model": "polynomial", "k1": 0.0, "k2": 0.0, "k3": 0.0},
             "scale_is_metric": metric, "frames": entries, **extra}
    path.write_text(json.dumps(track))
    return path


@pytest.fixture(scope="module")
def room_video(tmp_path_factory):
    """(room folder, its true capture, the room as an mp4 video)."""
    from backend.capture import read_capture
    from backend.capture.types import CaptureConfig
    from backend.eval.synth import generate_scene

    tmp = tmp_path_factory.mktemp("track")
    room = generate_scene("cluttered", 3, tmp / "room", 192, 144, 40, textured=True)
    truth = read_capture(room, CaptureConfig(max_frames=0))
    video = tmp / "clip.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 30, (192, 144))
    for f in truth.frames:
        writer.write(cv2.cvtColor(f.rgb, cv2.COLOR_RGB2BGR))
    writer.release()
    return room, truth, video


@pytest.mark.slow
def test_solved_camera_replaces_sfm_and_keeps_its_metric_scale(room_video, tmp_path):
    from backend.capture import read_capture
    from backend.capture.ground_truth import load_ground_truth
    from backend.eval.rgb import depth_scores, pose_scores, umeyama

    room, truth, video = room_video
    K = truth.frames[0].K
    track = write_track(tmp_path / "camera_track.json", [(i, f.T_world_cam) for i, f in enumerate(truth.frames)],
                        K, 192, 144)
    out = tmp_path / "capture"
    result = subprocess.run([sys.executable, "-m", "backend", "capture", str(video), "--camera-track", str(track),
                             "-o", str(out)], cwd=REPO, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    meta = json.loads((out / "capture.json").read_text())
    assert meta["estimated"]["poses"] == "blender_track" and meta["estimated"]["depth"] == "mvs"
    assert meta["estimated"]["scale"]["source"] == "tracking" and meta["estimated"]["camera_track"] == str(track)
    assert meta["up"] == [0.0, 0.0, 1.0]
    assert len(meta["frames"]) >= 36  # a frame may lose its depth to the consistency check, no more

    estimated = read_capture(out)
    index = [int(f.source.split("#")[1]) for f in estimated.frames]
    assert all(np.allclose(f.K, K, atol=1e-6) for f in estimated.frames)
    poses = pose_scores([f.T_world_cam for f in estimated.frames], [truth.frames[i].T_world_cam for i in index])
    assert poses["ate_cm"] < 0.5 and poses["scale_error_pct"] < 0.5  # the track's poses, untouched but levelled
    _, R, _ = umeyama(np.stack([f.T_world_cam[:3, 3] for f in estimated.frames]),
                      np.stack([truth.frames[i].T_world_cam[:3, 3] for i in index]))
    assert R[2, 2] > 0.999  # levelled: the track's tilted world comes back with +Z up, as the truth
    gt = load_ground_truth(room)
    depth = depth_scores([f.depth for f in estimated.frames], [truth.frames[i].depth for i in index],
                         [gt.instances(i) for i in index])
    assert depth["abs_rel"] < 0.05 and depth["delta1"] > 0.95  # metric as delivered: no scale alignment
    assert depth["completeness"] > 0.25


@pytest.mark.slow
def test_a_track_without_metric_scale_takes_it_from_the_camera_height(room_video, tmp_path):
    from backend.capture import read_capture
    from backend.config import load_config
    from backend.eval.rgb import pose_scores

    _, truth, video = room_video
    track = write_track(tmp_path / "camera_track.json", [(i, f.T_world_cam) for i, f in enumerate(truth.frames)],
                        truth.frames[0].K, 192, 144, scale=0.37, metric=False)
    estimated = read_capture(video, load_config({"camera_track": str(track)}).capture)
    assert estimated.estimated["scale"]["source"] in ("camera_height", "table_height")
    index = [int(f.source.split("#")[1]) for f in estimated.frames]
    poses = pose_scores([f.T_world_cam for f in estimated.frames], [truth.frames[i].T_world_cam for i in index])
    assert poses["ate_cm"] < 0.5 and poses["scale_error_pct"] < 15.0


def test_track_frames_pick_the_keyframes_and_a_resized_clip_scales_K(room_video, tmp_path):
    from backend.capture import readers, source
    from backend.capture.rgb import track as camera_track
    from backend.config import load_config

    _, truth, video = room_video
    K = truth.frames[0].K
    solved = list(range(5, 30, 2))  # a solve that covers only part of the clip
    path = write_track(tmp_path / "t.json", [(i, truth.frames[i].T_world_cam) for i in solved], K * [[2], [2], [1]],
                       384, 288)
    options = load_config({"camera_track": str(path)}).capture
    track = camera_track.read_track(path)
    parsed = camera_track.restrict_to_track(readers.parse(video, options), track)
    assert [fs.rgb_index for fs in parsed.frames] == solved
    frame = source.load(parsed, options).frames[0]
    assert frame.source == "clip.mp4#5"
    assert np.allclose(camera_track.pose_of(frame, track), _track_world() @ truth.frames[5].T_world_cam)
    # K was given for a 384x288 clip: at 192x144 it is the true K again (pixel centres kept).
    assert np.allclose(camera_track.intrinsics_for(track, 192, 144), K, atol=0.3)


def _break(field, value):
    def edit(track):
        track[field] = value
    return edit


BAD_TRACKS = {
    "other frames": (lambda t: t.update(frames=[{"frame": 900 + i, "T_world_cam": f["T_world_cam"]}
                                                for i, f in enumerate(t["frames"])]), ["900-", "Frame Offset"]),
    "not rigid": (lambda t: t["frames"][3].update(T_world_cam=(2 * np.eye(4)).tolist()),
                  ["frames[3].T_world_cam", "rigid"]),
    "division lens": (lambda t: t.update(distortion={"model": "division", "k1": 0.1, "k2": 0.0}),
                      ["'division'", "Polynomial"]),
    "no K": (_break("K", None), ["\"K\"", "Solve Camera Motion"]),
    "other clip": (lambda t: t.update(width=100, height=100), ["100x100", "another clip"]),
}


@pytest.mark.parametrize("case", sorted(BAD_TRACKS))
def test_a_bad_track_is_refused_naming_the_file(room_video, tmp_path, capsys, case):
    _, truth, video = room_video
    edit, phrases = BAD_TRACKS[case]
    path = write_track(tmp_path / "camera_track.json", [(i, f.T_world_cam) for i, f in enumerate(truth.frames)],
                       truth.frames[0].K, 192, 144)
    track = json.loads(path.read_text())
    edit(track)
    path.write_text(json.dumps(track))
    out = tmp_path / "out"
    assert main(["capture", str(video), "--camera-track", str(path), "-o", str(out)]) == 2
    message = capsys.readouterr().err
    for phrase in phrases:
        assert phrase in message, message
    assert "Traceback" not in message and not out.exists()


def test_a_missing_track_is_refused(room_video, tmp_path, capsys):
    _, _, video = room_video
    out = tmp_path / "out"
    assert main(["capture", str(video), "--camera-track", str(tmp_path / "nope.json"), "-o", str(out)]) == 2
    message = capsys.readouterr().err
    assert "nope.json does not exist" in message and not out.exists()


def test_a_track_is_refused_for_an_rgbd_capture(room_video, tmp_path, capsys):
    room, truth, _ = room_video
    path = write_track(tmp_path / "camera_track.json", [(i, f.T_world_cam) for i, f in enumerate(truth.frames)],
                       truth.frames[0].K, 192, 144)
    refuse_out = tmp_path / "out"
    assert main(["capture", str(room), "--camera-track", str(path), "-o", str(refuse_out)]) == 2
    assert "only for RGB-only input" in capsys.readouterr().err and not refuse_out.exists()



def test_scene_scores_see_the_estimate_in_the_true_world_with_its_own_labels(room_video, tmp_path):
    """eval rgb --scene: an estimate off by a similarity is moved back onto the truth, and its keyframes get
    their own instance images, so AP and Chamfer compare like with like."""
    from dataclasses import replace

    from backend.capture.ground_truth import load_ground_truth
    from backend.eval.rgb import aligned_to_truth, with_ground_truth

    room, truth, _ = room_video
    index = [3, 7, 8, 20, 31]
    S = _track_world()
    est = replace(truth, frames=[replace(truth.frames[i], T_world_cam=S @ truth.frames[i].T_world_cam,
                                         depth=truth.frames[i].depth * 0.5, source=f"{i:06d}.png") for i in index])
    for f in est.frames:  # the estimate is half size, in the tilted world
        f.T_world_cam[:3, 3] *= 0.5
    aligned = aligned_to_truth(est, truth, index)
    for f, i in zip(aligned.frames, index):
        np.testing.assert_allclose(f.T_world_cam, truth.frames[i].T_world_cam, atol=1e-6)
        np.testing.assert_allclose(f.depth, truth.frames[i].depth, rtol=1e-5)
    gt = load_ground_truth(room)
    folder = with_ground_truth(aligned, gt, index, tmp_path / "aligned")
    copied = load_ground_truth(folder)
    for k, i in enumerate(index):
        assert np.array_equal(copied.instances(k), gt.instances(i))
    assert [o.id for o in copied.objects] == [o.id for o in gt.objects]

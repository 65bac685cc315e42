"""RGB-only structure from motion: OpenCV's SIFT stands in for COLMAP's (four times cheaper), so its
features must be COLMAP's own as the matcher and mapper see them."""

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

from backend.capture.rgb.sfm import sift_features


def textured_frame(seed: int = 0) -> np.ndarray:
    """A 320 x 240 RGB frame of blurred blobs: corners and blobs at every scale, like a cluttered room."""
    rng = np.random.default_rng(seed)
    grey = np.zeros((240, 320), np.float32)
    for size in (8, 20, 48):
        noise = rng.random((240 // size + 2, 320 // size + 2)).astype(np.float32)
        grey += cv2.resize(noise, (320, 240), interpolation=cv2.INTER_CUBIC)[:240, :320]
    grey = cv2.normalize(grey, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return cv2.cvtColor(grey, cv2.COLOR_GRAY2RGB)


@pytest.mark.filterwarnings("ignore:pycolmap.Sift is deprecated")
def test_opencv_sift_gives_colmaps_keypoints_and_descriptors():
    pycolmap = pytest.importorskip("pycolmap")
    rgb = textured_frame()
    options = pycolmap.FeatureExtractionOptions()
    options.use_gpu = False
    options.sift.first_octave = -1
    options.sift.max_num_features = 2048
    theirs, their_desc = pycolmap.Sift(options, pycolmap.Device.cpu).extract(
        cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32) / 255.0)
    ours, our_desc = sift_features(rgb, 2048)
    assert len(ours) > 100 and our_desc.dtype == np.uint8
    distance, nearest = cKDTree(ours[:, :2]).query(np.asarray(theirs)[:, :2])
    # The same pixel convention (centres at +0.5): most of COLMAP's keypoints have one of ours on top of them.
    same = distance < 0.05
    assert same.mean() > 0.6, f"only {same.mean():.0%} of COLMAP's keypoints coincide with ours"
    a = np.asarray(getattr(their_desc, "data", their_desc), np.float64)[same]
    b = our_desc[nearest[same]].astype(np.float64)
    cosine = (a * b).sum(1) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))
    assert np.median(cosine) > 0.98  # RootSIFT as COLMAP normalises it


def test_large_frames_start_sift_at_their_own_size():
    rgb = textured_frame(1)
    big = cv2.resize(rgb, (1280, 960), interpolation=cv2.INTER_CUBIC)
    small_keypoints, _ = sift_features(rgb, 4096)
    big_keypoints, _ = sift_features(big, 4096)
    # Halved before OpenCV's doubling, the 1280 x 960 frame finds the same keypoints as the 320 x 240 one, x 4.
    distance, _ = cKDTree(big_keypoints[:, :2] / 4).query(small_keypoints[:, :2])
    assert np.median(distance) < 0.5



def test_one_loop_candidate_per_frame_finds_where_the_walk_comes_back():
    """The default of one look-alike per frame (the cheaper matching) still pairs the frames where a walk
    returns to its start, and adds at most one far pair per frame."""
    from backend.capture.rgb.config import EstimateConfig
    from backend.capture.rgb.sfm import loop_pairs

    config = EstimateConfig()
    assert config.loop_candidates == 1
    views = [textured_frame(seed) for seed in range(30)]
    views[27] = np.roll(views[2], 3, axis=1)  # frame 27 sees again what frame 2 saw, slightly shifted
    pairs = loop_pairs(views, config.sequential_overlap, config.loop_candidates)
    assert (2, 27) in pairs
    assert len(pairs) <= len(views)
    assert all(j - i > config.sequential_overlap for i, j in pairs)


def test_plain_walls_get_features_from_their_faint_structure_but_noise_gets_none():
    """A frame of plain walls (faint shading and edges) is detected again at a lower contrast threshold, so
    structure from motion has something to track; a blank wall's sensor noise still gives no features."""
    from backend.capture.rgb import sfm

    faint = (128 + (textured_frame(3).astype(np.float32) - 128) * 0.1).astype(np.uint8)
    strict = cv2.SIFT_create(contrastThreshold=0.02, enable_precise_upscale=True)
    before = len(strict.detect(cv2.cvtColor(faint, cv2.COLOR_RGB2GRAY), None))
    assert before < sfm.LOW_TEXTURE_FEATURES
    assert len(sfm.sift_features(faint, 2048)[0]) >= max(2 * before, 100)
    rng = np.random.default_rng(1)
    blank = np.clip(180 + rng.normal(0, 0.5, (240, 320, 3)), 0, 255).astype(np.uint8)
    assert len(sfm.sift_features(blank, 2048)[0]) == 0


def test_the_focal_length_is_self_calibrated_from_the_pairs_fundamental_matrices():
    # A video's frame pairs, 320 x 240 at 275 px (the synthetic rooms' lens), with noisy fundamental matrices:
    # the mapper starts from this instead of COLMAP's 384 px guess, near which it stayed on the room video.
    from scipy.spatial.transform import Rotation

    from backend.capture.rgb.sfm import self_calibrated_focal

    rng = np.random.default_rng(0)
    K = np.array([[275.0, 0, 160], [0, 275.0, 120], [0, 0, 1]])
    Kinv = np.linalg.inv(K)
    fundamentals = []
    for _ in range(30):
        R = Rotation.from_rotvec(rng.normal(0, 0.1, 3)).as_matrix()
        t = rng.normal(0, 1, 3)
        tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
        F = Kinv.T @ tx @ R @ Kinv
        fundamentals.append(F / np.linalg.norm(F) + rng.normal(0, 1e-3 / 9, (3, 3)))
    focal = self_calibrated_focal(np.stack(fundamentals), np.ones(30), 320, 240, 160, 120)
    assert abs(focal - 275.0) < 0.02 * 275.0

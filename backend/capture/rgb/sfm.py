"""Camera poses and intrinsics of RGB-only keyframes by structure from motion (OpenCV SIFT, pycolmap).

The keyframes are written as PNGs into a scratch folder, SIFT features are extracted (OpenCV's, written
into COLMAP's database in COLMAP's conventions; one shared camera for a video; for photos one camera when
they share a size, with the EXIF focal length as a prior when the files carry one), pairs are matched
(sequential with loop candidates, or exhaustive for small photo sets), and the incremental mapper solves
the largest model. Its SIMPLE_RADIAL cameras are undistorted to pinhole for the later stages.
"""

import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from backend.capture.rgb.config import EstimateConfig
from backend.errors import Fire3DError
from backend.job import job_cores


@dataclass
class SfmResult:
    """What structure from motion solved, in its own (unscaled, unlevelled) world frame."""

    registered: list[int]
    """Indices (into the keyframes given) of the frames that registered, in order."""
    K: dict[int, np.ndarray]
    """Pinhole intrinsics per registered frame (after undistortion)."""
    T_world_cam: dict[int, np.ndarray]
    """Camera-to-world per registered frame, OpenCV axes."""
    distortion: dict[int, float]
    """SIMPLE_RADIAL k1 per registered frame (0: none)."""
    points: np.ndarray
    """(N, 3) sparse 3D points."""
    visible: dict[int, np.ndarray]
    """Per registered frame, indices into ``points`` it observes."""
    rotation_only_pairs: float = 0.0
    """Share of the matched frame pairs whose matches a homography explains as well as epipolar geometry
    (COLMAP's planar-or-panoramic verdict): near 1 when the camera only turned on the spot."""
    timings: dict[str, float] = field(default_factory=dict)


def exif_focal_px(path: str | Path, width: int, height: int) -> float | None:
    """Focal length in pixels of an image of ``width`` × ``height`` from the file's EXIF, if it has one.

    Uses the 35 mm equivalent focal length (scaled by the image diagonal, so it survives resizing).
    """
    try:
        from PIL import Image

        with Image.open(path) as img:
            exif = img.getexif()
            sub = exif.get_ifd(0x8769) if exif else {}
    except Exception:  # noqa: BLE001 - a file without readable EXIF simply has no prior
        return None
    f35 = sub.get(0xA405) or exif.get(0xA405) if exif else None
    if not f35:
        return None
    return float(f35) * float(np.hypot(width, height)) / float(np.hypot(36.0, 24.0))


def _global_descriptor(rgb: np.ndarray) -> np.ndarray:
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    small = cv2.resize(grey, (32, 24), interpolation=cv2.INTER_AREA).astype(np.float32).ravel()
    small -= small.mean()
    return small / (np.linalg.norm(small) + 1e-6)


def loop_pairs(images: list[np.ndarray], overlap: int, per_frame: int) -> list[tuple[int, int]]:
    """Far-apart frame pairs that look alike (tiny-image correlation): where a walk comes back."""
    if per_frame <= 0 or len(images) <= overlap + 1:
        return []
    desc = np.stack([_global_descriptor(im) for im in images])
    sim = desc @ desc.T
    n = len(images)
    idx = np.arange(n)
    sim[np.abs(idx[:, None] - idx[None, :]) <= overlap] = -np.inf
    pairs = set()
    for i in range(n):
        for j in np.argsort(-sim[i])[:per_frame]:
            if np.isfinite(sim[i, j]):
                pairs.add((min(i, int(j)), max(i, int(j))))
    return sorted(pairs)


def _camera_params(frames, shared: bool, names: list[str]) -> tuple[str, str]:
    """(pycolmap camera mode name, SIMPLE_RADIAL params "f,cx,cy,k" or "" for the default guess)."""
    h, w = frames[0].rgb.shape[:2]
    if not shared:
        return "PER_IMAGE", ""
    focal = None
    for name in [n for n in names if n and Path(n).is_file()][:EXIF_PROBES]:
        focal = exif_focal_px(name, w, h)
        if focal:
            break
    params = f"{focal},{(w - 1) / 2},{(h - 1) / 2},0" if focal else ""
    return "SINGLE", params


def solve(frames, sources: list[str], is_video: bool, config: EstimateConfig, job=None) -> SfmResult:
    """Poses and pinhole intrinsics of ``frames`` (decoded keyframes); ``sources`` are their original files."""
    import time

    import pycolmap

    # COLMAP's progress and solver warnings would bury the job's own messages; its errors still show.
    pycolmap.logging.minloglevel = max(int(pycolmap.logging.minloglevel), int(pycolmap.logging.Level.ERROR.value))
    # The same clip always gives the same cameras: one seed, every two-view RANSAC seeded on its own, one thread
    # for matching and verification (with several, 1 run in 8 of a 24-frame test room verified other inliers and
    # moved cameras by 1 cm; one thread costs about 1 s on 60 keyframes) and one for the mapper (threads reorder
    # bundle-adjustment sums, and on a small clip that changes which frames register).
    pycolmap.set_random_seed(0)
    timings: dict[str, float] = {}
    n = len(frames)
    sizes = {f.rgb.shape[:2] for f in frames}
    shared = is_video or len(sizes) == 1
    mode, params = _camera_params(frames, shared, sources if not is_video else [])
    matching = config.matching
    if matching == "auto":
        matching = "exhaustive" if (not is_video and n <= config.exhaustive_max_frames) else "sequential"

    with tempfile.TemporaryDirectory(prefix="fire3d-sfm-") as tmp:
        tmp = Path(tmp)
        image_dir = tmp / "images"
        image_dir.mkdir()
        names = [f"{i:06d}.png" for i in range(n)]
        for name, frame in zip(names, frames):
            # Only their sizes are read back (no point colours): the fastest PNG compression will do.
            cv2.imwrite(str(image_dir / name), cv2.cvtColor(frame.rgb, cv2.COLOR_RGB2BGR),
                        [cv2.IMWRITE_PNG_COMPRESSION, 1])
        db = tmp / "database.db"

        t = time.perf_counter()
        reader = pycolmap.ImageReaderOptions()
        reader.camera_model = "SIMPLE_RADIAL"
        if params:
            reader.camera_params = params
        pycolmap.Database.open(db).close()  # an empty database, then the cameras and images
        pycolmap.import_images(db, image_dir, camera_mode=getattr(pycolmap.CameraMode, mode), image_names=names,
                               options=reader)
        write_features(db, {name: frame.rgb for name, frame in zip(names, frames)}, config.max_features)
        timings["features"] = time.perf_counter() - t
        if job is not None:
            job.report("capture", 0.2, f"SIFT features of {n} keyframes")

        t = time.perf_counter()
        matcher = pycolmap.FeatureMatchingOptions()
        matcher.use_gpu = False
        matcher.num_threads = 1
        verification = pycolmap.TwoViewGeometryOptions()
        verification.ransac.random_seed = 0
        # A pair of far-apart frames with few, mostly wrong matches runs RANSAC to its trial limit (10000 by
        # default, the larger share of the verification time); a true pair of keyframes has half or more
        # inliers and is settled within a few hundred trials.
        verification.ransac.max_num_trials = VERIFY_MAX_TRIALS
        if matching == "exhaustive":
            pycolmap.match_exhaustive(db, matching_options=matcher, verification_options=verification,
                                      device=pycolmap.Device.cpu)
        else:
            pairing = pycolmap.SequentialPairingOptions()
            pairing.overlap = config.sequential_overlap
            pairing.quadratic_overlap = True
            pycolmap.match_sequential(db, matching_options=matcher, pairing_options=pairing,
                                      verification_options=verification, device=pycolmap.Device.cpu)
            loops = loop_pairs([f.rgb for f in frames], config.sequential_overlap, config.loop_candidates)
            if loops:
                pairs_file = tmp / "loop_pairs.txt"
                pairs_file.write_text("".join(f"{names[i]} {names[j]}\n" for i, j in loops))
                imported = pycolmap.ImportedPairingOptions()
                imported.match_list_path = pairs_file
                pycolmap.match_image_pairs(db, matching_options=matcher, pairing_options=imported,
                                           verification_options=verification, device=pycolmap.Device.cpu)
        timings["matching"] = time.perf_counter() - t
        if job is not None:
            job.report("capture", 0.35, f"{matching} matching done")

        rotation_only = _rotation_only_share(db)
        if mode == "SINGLE" and not params:
            # Without an EXIF prior the mapper starts from COLMAP's guess (1.2 × the larger side) and, on a video
            # whose pairs barely constrain the focal length, often stays near it: from one database, mapper seeds
            # 0-7 gave 275-374 px and ATE 0.5-34 cm on the room video (true focal 275). Started within a few per
            # cent, every seed converges to the same cameras.
            _start_from_self_calibrated_focal(db)

        t = time.perf_counter()
        options = pycolmap.IncrementalPipelineOptions()
        options.multiple_models = True  # a failed start (a degenerate first pair) does not end the search
        options.random_seed = 0
        options.num_threads = 1
        options.ba_refine_principal_point = False
        # Small keyframes (320x240) see a few hundred features each: relax the defaults, tuned for megapixels.
        options.min_num_matches = 15
        options.mapper.init_min_num_inliers = 50
        options.mapper.init_min_tri_angle = 8.0
        options.mapper.abs_pose_min_num_inliers = 15
        options.mapper.abs_pose_min_inlier_ratio = 0.2
        # Keyframes are few and overlap well: global bundle adjustment only when the model has doubled, with fewer
        # iterations and one refinement pass (the local adjustments after each frame keep the path right; this
        # halves the mapping time at the same ATE on the dev rooms), and no point colours (unused).
        options.ba_global_frames_ratio = 2.0
        options.ba_global_points_ratio = 2.0
        options.ba_global_max_num_iterations = 10
        options.ba_local_max_num_iterations = 5
        options.ba_global_max_refinements = 1
        options.ba_local_max_refinements = 1
        options.extract_colors = False
        (tmp / "sparse").mkdir()
        models = pycolmap.incremental_mapping(db, image_dir, tmp / "sparse", options)
        timings["mapping"] = time.perf_counter() - t

    if not models:
        raise Fire3DError(
            f"structure from motion found no consistent camera motion in the {n} keyframes: the frames share too "
            "few features (blank walls, blur) or the camera only turned on the spot. Film a textured, well-lit "
            "room while walking sideways past it, not panning from one place.", code="bad_input")
    model = max(models.values(), key=lambda m: m.num_reg_images())
    result = _read_model(model, names, frames, timings)
    result.rotation_only_pairs = rotation_only
    return result


VERIFY_MAX_TRIALS = 1000
"""RANSAC trials at most per pair in two-view verification (see :func:`solve`)."""

EXIF_PROBES = 3
"""The EXIF focal length prior is looked for in this many photos at most: a set's photos share a camera, so when
the first few carry none the rest do not either (and opening every file costs a second on 60 frames)."""

LOW_TEXTURE_FEATURES = 500
"""A frame with fewer SIFT features than this at the normal contrast threshold is detected again at
:data:`LOW_TEXTURE_CONTRAST` (textured dev rooms have 780 or more per frame, so they are unchanged)."""
LOW_TEXTURE_CONTRAST = 0.005
"""A quarter of the normal threshold: plain-walled dev rooms 1 and 2 register (97 %, 100 %) with ATE 4.5 and
2.0 cm instead of being refused and 30 cm; noise on a blank wall still gives none."""

UPSAMPLE_MAX_SIZE = 800
"""SIFT starts from the image doubled (first octave −1) only for frames up to this size (small frames have
too few features otherwise); larger frames start at their own resolution."""


def sift_features(rgb: np.ndarray, max_features: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, 6) COLMAP keypoints (x, y with pixel centres at +0.5, then the affine shape) and (N, 128) uint8
    RootSIFT descriptors of one frame, by OpenCV's SIFT: the same keypoints and descriptors as COLMAP's CPU
    SIFT (positions within 0.001 px, descriptor cosine 0.996 on our frames) at about a quarter of its CPU time."""
    grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    # OpenCV always doubles the image first; for a large frame, halving it first starts at its own size.
    factor = 2.0 if max(grey.shape) > UPSAMPLE_MAX_SIZE else 1.0
    if factor > 1:
        grey = cv2.resize(grey, (grey.shape[1] // 2, grey.shape[0] // 2), interpolation=cv2.INTER_AREA)
    # Contrast threshold 0.02 over 3 layers per octave is COLMAP's peak threshold (0.02 / 3), half OpenCV's
    # default; the precise upscale maps pixel x to 2x (the default shifts keypoints, which cost 0.3 cm of ATE).
    sift = cv2.SIFT_create(contrastThreshold=0.02, enable_precise_upscale=True)
    keypoints = sift.detect(grey, None)
    if len(keypoints) < LOW_TEXTURE_FEATURES:
        # A frame of plain walls: the faint structure there is (edges, shading) is all SfM can track.
        sift = cv2.SIFT_create(contrastThreshold=LOW_TEXTURE_CONTRAST, enable_precise_upscale=True)
        keypoints = sift.detect(grey, None)
    if len(keypoints) > max_features:
        # Like COLMAP, keep the coarsest scales (OpenCV would keep the strongest responses, mostly fine-scale
        # features that do not survive the change of viewpoint between photos: 13 of 25 kitchen photos registered).
        order = np.argsort([-k.size for k in keypoints], kind="stable")[:max_features]
        keypoints = [keypoints[i] for i in order]
    keypoints, desc = sift.compute(grey, keypoints)
    if desc is None or not len(keypoints):
        return np.zeros((0, 6), np.float32), np.zeros((0, 128), np.uint8)
    xy = (np.array([k.pt for k in keypoints], np.float32) + 0.5) * factor
    scale = np.array([k.size for k in keypoints], np.float32) / 2 * factor
    angle = np.radians(np.array([k.angle for k in keypoints], np.float32))
    cos, sin = scale * np.cos(angle), scale * np.sin(angle)
    shape = np.column_stack([xy, cos, -sin, sin, cos]).astype(np.float32)
    # COLMAP's descriptor normalisation: L1, square root (RootSIFT), then 512 × value as bytes.
    desc = np.sqrt(desc / np.maximum(desc.sum(1, keepdims=True), 1e-12))
    return shape, np.minimum(np.round(desc * 512), 255).astype(np.uint8)


def write_features(db_path, images: dict[str, np.ndarray], max_features: int) -> None:
    """SIFT keypoints and descriptors of ``images`` (by database image name) into the COLMAP database,
    the frames in parallel (OpenCV releases the GIL; each frame's result does not depend on the others)."""
    from concurrent.futures import ThreadPoolExecutor

    import pycolmap

    names = list(images)
    with ThreadPoolExecutor(max_workers=job_cores()) as pool:
        features = dict(zip(names, pool.map(lambda name: sift_features(images[name], max_features), names)))
    db = pycolmap.Database.open(db_path)
    try:
        for image in db.read_all_images():
            keypoints, desc = features[image.name]
            db.write_keypoints(image.image_id, keypoints)
            db.write_descriptors(image.image_id, pycolmap.FeatureDescriptors(pycolmap.FeatureExtractorType.SIFT, desc))
    finally:
        db.close()


SELF_CALIBRATION_MIN_PAIRS = 8
"""Fewer frame pairs with a fundamental matrix than this leave the focal length at COLMAP's guess."""


def self_calibrated_focal(fundamentals: np.ndarray, weights: np.ndarray, width: int, height: int,
                          cx: float, cy: float) -> float | None:
    """The focal length (pixels) of one pinhole camera, square pixels and principal point (cx, cy), that makes
    the (N, 3, 3) fundamental matrices of its frame pairs most like essential matrices: for the right K,
    E = Kᵀ F K has two equal singular values (Mendonça and Cipolla's self-calibration), scored as the
    ``weights``-weighted mean of (σ1 − σ2) / σ1 over a grid of 0.3-3 × the larger side. None when the best
    focal lies on the grid's edge (the pairs do not constrain it)."""
    side = max(width, height)
    focals = np.geomspace(0.3, 3.0, 301) * side
    weights = weights / weights.sum()
    costs = []
    for f in focals:
        K = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
        s = np.linalg.svd(K.T @ fundamentals @ K, compute_uv=False)
        costs.append(float(weights @ ((s[:, 0] - s[:, 1]) / np.maximum(s[:, 0], 1e-300))))
    best = int(np.argmin(costs))
    if best in (0, len(focals) - 1):
        return None
    # A parabola through the best grid point and its neighbours (the grid is uniform in log focal).
    a, b, c = costs[best - 1], costs[best], costs[best + 1]
    step = (a - c) / (2 * (a - 2 * b + c)) if a - 2 * b + c > 0 else 0.0
    return float(np.exp(np.log(focals[best]) + step * np.log(focals[1] / focals[0])))


def _start_from_self_calibrated_focal(db_path) -> None:
    """Set the shared camera's starting focal length in the database to :func:`self_calibrated_focal` of the
    verified pairs (COLMAP's uncalibrated verdicts carry a fundamental matrix); the mapper still refines it."""
    import pycolmap

    db = pycolmap.Database.open(db_path)
    try:
        (camera,) = db.read_all_cameras()
        _, geometries = db.read_two_view_geometries()
        pairs = [g for g in geometries if g.config == pycolmap.TwoViewGeometryConfiguration.UNCALIBRATED]
        if len(pairs) < SELF_CALIBRATION_MIN_PAIRS:
            return
        _, cx, cy, k1 = camera.params
        focal = self_calibrated_focal(np.stack([np.asarray(g.F) for g in pairs]),
                                      np.array([len(g.inlier_matches) for g in pairs], np.float64),
                                      camera.width, camera.height, cx, cy)
        if focal is not None:
            camera.params = [focal, cx, cy, k1]
            db.update_camera(camera)
    finally:
        db.close()


def _rotation_only_share(db_path) -> float:
    import pycolmap

    db = pycolmap.Database.open(db_path)
    try:
        _, geometries = db.read_two_view_geometries()
    finally:
        db.close()
    Config = pycolmap.TwoViewGeometryConfiguration
    verified = [g for g in geometries if g.config not in (Config.UNDEFINED, Config.DEGENERATE, Config.WATERMARK)]
    flat = [g for g in verified if g.config in (Config.PANORAMIC, Config.PLANAR_OR_PANORAMIC)]
    return len(flat) / len(verified) if verified else 0.0


def _read_model(model, names: list[str], frames, timings: dict[str, float]) -> SfmResult:
    index = {name: i for i, name in enumerate(names)}
    point_ids = list(model.point3D_ids()) if hasattr(model, "point3D_ids") else list(model.points3D.keys())
    row = {pid: r for r, pid in enumerate(point_ids)}
    points = np.array([model.points3D[pid].xyz for pid in point_ids], dtype=np.float64).reshape(-1, 3)
    K, poses, distortion, visible = {}, {}, {}, {}
    for image in model.images.values():
        if not image.has_pose:
            continue
        i = index[image.name]
        cam = image.camera
        f, cx, cy, k1 = (list(cam.params) + [0.0])[:4]
        K[i] = np.array([[f, 0, cx], [0, f, cy], [0, 0, 1]], dtype=np.float64)
        distortion[i] = float(k1) if cam.model_name == "SIMPLE_RADIAL" else 0.0
        cam_from_world = image.cam_from_world()
        T = np.eye(4)
        T[:3, :3] = cam_from_world.rotation.matrix()
        T[:3, 3] = cam_from_world.translation
        poses[i] = np.linalg.inv(T)
        ids = [p.point3D_id for p in image.points2D if p.has_point3D()]
        visible[i] = np.array([row[p] for p in ids if p in row], dtype=np.int64)
    registered = sorted(poses)
    return SfmResult(registered=registered, K=K, T_world_cam=poses, distortion=distortion, points=points,
                     visible=visible, timings=timings)


def undistort(rgb: np.ndarray, K: np.ndarray, k1: float) -> np.ndarray:
    """The pinhole image with the same ``K`` (SIMPLE_RADIAL distortion removed)."""
    if abs(k1) < 1e-6:
        return rgb
    return cv2.undistort(rgb, K, np.array([k1, 0.0, 0.0, 0.0]))

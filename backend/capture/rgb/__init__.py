"""RGB-only captures (a video, a photo set): camera poses, intrinsics, metric depth and scale, estimated.

``estimate_capture`` turns decoded keyframes without depth or poses into a posed RGB-D capture,
in four steps: structure from motion (:mod:`.sfm`, pycolmap SIFT on the CPU; or a camera solved in
Blender, :mod:`.track`), dense depth by
multi-view stereo (:mod:`.stereo`, a batched torch plane sweep, on a GPU when there is one),
planar filling of textureless walls and floors (:mod:`.planes`), and metric scale (:mod:`.scale`,
from the camera height above the floor or a known distance), then levelling (+Z up, floor at z = 0)
with the floor found for the scale. What was estimated, and how, is recorded in
``Capture.estimated`` (DESIGN.md).
"""

from backend.capture.rgb.config import EstimateConfig

__all__ = ["EstimateConfig", "estimate_capture"]


def estimate_capture(capture, config: EstimateConfig, job=None, track=None, level: bool = True):
    """A copy of ``capture`` (RGB-only keyframes) with estimated ``K``, ``T_world_cam`` and metric depth.

    With ``track`` (a :class:`backend.capture.rgb.track.CameraTrack` matched to the frames, see
    :func:`~backend.capture.rgb.track.restrict_to_track`) its solved poses and intrinsics replace structure
    from motion, and its scale is kept when it is metric.

    ``level``: also level it (+Z up, floor at z = 0) with the floor its scale came from; else ``up`` stays None.

    Frames that structure from motion cannot register are dropped (and reported in
    ``estimated["dropped"]``). Raises :class:`backend.errors.Fire3DError` for input that cannot give
    a reconstruction: one photo, too few frames, no camera translation, too few features.
    """
    from backend.capture.rgb.estimate import run

    return run(capture, config, job, track, level)


"""Camera paths like a person walking the room with a phone.

The walker circles the room at 1.2–1.7 m, looking at each object in turn (ordered by their
angle around the room centre, so the path is one smooth loop) and stepping close to every
other one. Key poses are joined with periodic cubic splines; positions that would put the
camera inside or right against a tall object are pulled back towards the walking loop.
"""

import numpy as np
from scipy.interpolate import CubicSpline

from backend.eval.synth.scene import Scene
from backend.geometry import look_at


def intrinsics(width: int, height: int, hfov_deg: float) -> np.ndarray:
    """OpenCV pinhole K with square pixels and the principal point at the image centre."""
    f = (width / 2) / np.tan(np.radians(hfov_deg) / 2)
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])



def _blocked(scene: Scene, eye: np.ndarray, clearance: float = 0.5) -> bool:
    """True when the eye is within ``clearance`` of an object reaching up near eye height."""
    for obj in scene.objects:
        if obj.top_z < eye[2] - 0.45:
            continue
        local = obj.obb.to_local(eye[None])[0]
        if np.all(np.abs(local[:2]) <= obj.obb.extents[:2] / 2 + clearance):
            return True
    lx, ly = scene.room.size
    return abs(eye[0]) > lx / 2 - 0.25 or abs(eye[1]) > ly / 2 - 0.25


def _clear_view(scene: Scene, index: int) -> np.ndarray:
    """An eye close to object ``index``, looking down at it past the other objects.

    Of 16 directions around it (room-centre side first), the first whose eye is free and
    whose line of sight passes through no other object's box.
    """
    obj = scene.objects[index]
    c = obj.obb.center
    reach = np.linalg.norm(obj.obb.extents[:2]) / 2 + 0.6
    to_centre = float(np.arctan2(-c[1], -c[0]))
    others = [o.obb for k, o in enumerate(scene.objects) if k != index and o.support != obj.id]
    for step in range(16):
        a = to_centre + (step + 1) // 2 * (np.pi / 8) * (1 if step % 2 else -1)
        eye = np.array([c[0] + np.cos(a) * reach, c[1] + np.sin(a) * reach, 1.65])
        sight = eye + np.linspace(0.0, 0.9, 12)[:, None] * (c - eye)
        if not _blocked(scene, eye) and not any(np.any(b.contains(sight, margin=0.02)) for b in others):
            return eye
    return np.array([c[0] + np.cos(to_centre) * reach, c[1] + np.sin(to_centre) * reach, 1.65])


def walk_path(scene: Scene, n_frames: int, rng: np.random.Generator, focus: tuple[int, ...] = ()) -> list[np.ndarray]:
    """``n_frames`` camera-to-world poses on a smooth loop around the room.

    ``focus`` lists objects (by index) that get an extra key pose looking down at them from
    close by, from the room-centre side: the generator asks for it when an object was seen
    in too few frames (hidden behind others).
    """
    lx, ly = scene.room.size
    radii = np.array([lx, ly]) / 2 * rng.uniform(0.55, 0.7)

    def on_loop(angle: float, height: float) -> np.ndarray:
        return np.array([np.cos(angle) * radii[0], np.sin(angle) * radii[1], height])

    # Key poses (angle around the room, eye, target, eye on the loop, close-up allowed):
    # each object is looked at from the opposite side of the loop.
    keys = []
    for obj in scene.objects:
        c = obj.obb.center
        a = float(np.arctan2(c[1], c[0]) + np.pi + rng.uniform(-0.15, 0.15)) % (2 * np.pi)
        eye = on_loop(a, rng.uniform(1.2, 1.7))
        keys.append((a, eye, c, eye, True))
    for i in focus:
        eye = _clear_view(scene, i)
        a = float(np.arctan2(eye[1], eye[0])) % (2 * np.pi)
        keys.append((a, eye, scene.objects[i].obb.center, on_loop(a, eye[2]), False))
    if len(keys) < 4:  # a spline loop needs a few keys: add looks at the room centre
        for a in np.linspace(0, 2 * np.pi, 4, endpoint=False) + rng.uniform(0, np.pi / 2):
            eye = on_loop(a % (2 * np.pi), rng.uniform(1.2, 1.7))
            keys.append((a % (2 * np.pi), eye, np.array([0.0, 0.0, 0.6]), eye, False))
    keys.sort(key=lambda k: k[0])
    eyes = np.array([k[1] for k in keys], dtype=np.float64)
    targets = np.array([k[2] for k in keys], dtype=np.float64)
    loop_eyes = np.array([k[3] for k in keys], dtype=np.float64)
    n_keys = len(keys)
    for k in range(0, n_keys, 2):  # step in close to every other object
        if not keys[k][4]:
            continue
        to_obj = targets[k, :2] - eyes[k, :2]
        dist = np.linalg.norm(to_obj)
        want = rng.uniform(0.9, 1.3)
        if dist > want:
            eyes[k, :2] += to_obj * (1 - want / dist)
            eyes[k, 2] = rng.uniform(1.2, 1.4)
    # Hand-held aim wanders a little around the object, mostly a bit low (phones point down).
    targets = targets + np.c_[rng.normal(0, 0.1, (n_keys, 2)), rng.uniform(-0.15, 0.05, n_keys)]

    t_keys = np.arange(n_keys + 1) / n_keys

    def loop(values):
        return CubicSpline(t_keys, np.concatenate([values, values[:1]]), bc_type="periodic")

    eye_spline, target_spline, loop_spline = loop(eyes), loop(targets), loop(loop_eyes)
    t = (np.arange(n_frames) + rng.uniform(0, 1)) / n_frames
    rolls = np.radians(rng.normal(0, 2.0)) + np.radians(2.0) * np.sin(2 * np.pi * t * 3)
    poses = []
    for ti, roll in zip(t, rolls):
        eye, fallback = eye_spline(ti), loop_spline(ti)
        for w in np.linspace(0, 1, 11):  # pull back towards the loop, then towards the centre
            cand = (1 - w) * eye + w * fallback
            if not _blocked(scene, cand):
                break
        else:
            for w in np.linspace(0, 1, 11):
                cand = (1 - w) * fallback + w * np.array([0.0, 0.0, fallback[2]])
                if not _blocked(scene, cand):
                    break
        target = target_spline(ti)
        if np.linalg.norm(target[:2] - cand[:2]) < 0.3:  # never look straight down: look ahead along the walk
            ahead = loop_spline(ti, 1)[:2]
            target = np.array([*(cand[:2] + ahead / max(np.linalg.norm(ahead), 1e-9)), cand[2] - 0.6])
        poses.append(look_at(cand, target, roll))
    return poses


def perturb_pose(T: np.ndarray, rng: np.random.Generator, trans_sigma: float, rot_sigma_deg: float) -> np.ndarray:
    """The pose a tracker would report: small random rotation and translation error."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    angle = np.radians(rng.normal(0, rot_sigma_deg))
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
    out = T.copy()
    out[:3, :3] = R @ T[:3, :3]
    out[:3, 3] = T[:3, 3] + rng.normal(0, trans_sigma, 3)
    return out


def one_sided_path(scene: Scene, n_frames: int, rng: np.random.Generator) -> list[np.ndarray]:
    """A casual capture: half the time a 90–150° sweep standing on one side of the room, panning
    across it; otherwise a walk through the room along its longer axis, looking ahead and to
    the sides. Objects are seen from one side only."""
    lx, ly = scene.room.size
    t = np.linspace(0.0, 1.0, n_frames)
    poses = []
    if rng.random() < 0.5:
        side = rng.uniform(0, 2 * np.pi)
        span = np.radians(rng.uniform(90, 150))
        centre = np.array([np.cos(side), np.sin(side)]) * np.array([lx, ly]) * 0.3
        radius = 0.5 * min(lx, ly) * rng.uniform(0.6, 0.8)
        facing = side + np.pi
        for ti in t:
            a = facing + (ti - 0.5) * span
            eye = np.array([*centre + 0.15 * np.array([np.cos(a), np.sin(a)]) * np.sin(np.pi * ti),
                            rng.uniform(1.35, 1.6)])
            target = np.array([*(centre + radius * np.array([np.cos(a), np.sin(a)])), rng.uniform(0.3, 0.6)])
            poses.append(look_at(_unblocked(scene, eye), target, np.radians(rng.normal(0, 1.5))))
        return poses
    axis = 0 if lx >= ly else 1
    length = (lx, ly)[axis]
    start, end = -0.4 * length, 0.4 * length
    offset = rng.uniform(-0.15, 0.15) * (ly, lx)[axis]
    for ti in t:
        along = start + (end - start) * ti
        eye = np.zeros(3)
        eye[axis], eye[1 - axis], eye[2] = along, offset, rng.uniform(1.35, 1.6)
        look = np.zeros(3)
        swing = 1.1 * np.sin(2 * np.pi * 1.5 * ti)  # looks left, ahead and right as it walks
        look[axis], look[1 - axis] = np.cos(swing), np.sin(swing)
        poses.append(look_at(_unblocked(scene, eye), eye + 1.5 * look + np.array([0, 0, -1.0]),
                             np.radians(rng.normal(0, 1.5))))
    return poses


def _unblocked(scene: Scene, eye: np.ndarray) -> np.ndarray:
    """``eye``, or the nearest point towards the room centre that is not inside or against an object."""
    for w in np.linspace(0, 1, 11):
        cand = (1 - w) * eye + w * np.array([0.0, 0.0, eye[2]])
        if not _blocked(scene, cand, clearance=0.3):
            return cand
    return eye

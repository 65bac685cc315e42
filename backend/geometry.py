"""Oriented boxes and the object frame (DESIGN.md conventions).

An object's frame has its origin at the bottom centre of its gravity-aligned box, +Z up,
+X along the box's longer horizontal side. ``OBB.pose`` is that frame's object-to-world
matrix.
"""

from dataclasses import dataclass

import numpy as np


def yaw_rotation(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class OBB:
    """Oriented box: ``center`` (3,), ``rotation`` (3, 3) whose columns are the box axes in
    world, ``extents`` (3,) full side lengths along those axes, in metres."""

    center: np.ndarray
    rotation: np.ndarray
    extents: np.ndarray

    def __post_init__(self):
        self.center = np.asarray(self.center, dtype=np.float64).reshape(3)
        self.rotation = np.asarray(self.rotation, dtype=np.float64).reshape(3, 3)
        self.extents = np.asarray(self.extents, dtype=np.float64).reshape(3)

    @classmethod
    def from_yaw(cls, center, yaw: float, extents) -> "OBB":
        """A gravity-aligned box, canonicalised so +X is the longer horizontal side."""
        extents = np.asarray(extents, dtype=np.float64).copy()
        if extents[1] > extents[0]:
            extents[[0, 1]] = extents[[1, 0]]
            yaw += np.pi / 2
        yaw = (yaw + np.pi) % (2 * np.pi) - np.pi
        return cls(center, yaw_rotation(yaw), extents)

    @property
    def yaw(self) -> float:
        return float(np.arctan2(self.rotation[1, 0], self.rotation[0, 0]))

    @property
    def pose(self) -> np.ndarray:
        """4×4 object-to-world: origin at the bottom centre of the box."""
        T = np.eye(4)
        T[:3, :3] = self.rotation
        T[:3, 3] = self.center - self.rotation[:, 2] * (self.extents[2] / 2)
        return T

    @property
    def volume(self) -> float:
        return float(np.prod(self.extents))

    def corners(self) -> np.ndarray:
        """(8, 3) world-space corners."""
        signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
        return self.center + (signs * (self.extents / 2)) @ self.rotation.T

    def to_local(self, points: np.ndarray) -> np.ndarray:
        """World points → box-centred coordinates along the box axes."""
        return (np.asarray(points) - self.center) @ self.rotation

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        local = self.to_local(points)
        return np.all(np.abs(local) <= self.extents / 2 + margin, axis=-1)

    def to_json(self) -> dict:
        return {"center": self.center.tolist(), "rotation": self.rotation.tolist(),
                "extents": self.extents.tolist()}

    @classmethod
    def from_json(cls, d: dict) -> "OBB":
        return cls(d["center"], d["rotation"], d["extents"])


def look_at(eye: np.ndarray, target: np.ndarray, roll: float = 0.0) -> np.ndarray:
    """Camera-to-world pose (OpenCV axes: x right, y down, z forward) looking from eye at target."""
    eye, target = np.asarray(eye, dtype=np.float64), np.asarray(target, dtype=np.float64)
    z = target - eye
    z = z / np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    if np.linalg.norm(x) < 1e-6:  # looking straight up or down: any horizontal x axis will do
        x = np.array([1.0, 0.0, 0.0])
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    c, s = np.cos(roll), np.sin(roll)
    x, y = c * x + s * y, -s * x + c * y
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = eye
    return T


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a 4×4 rigid transform to (N, 3) points."""
    points = np.asarray(points)
    return points @ T[:3, :3].T + T[:3, 3]


def is_rigid(T: np.ndarray, tol: float = 1e-3) -> bool:
    """True when ``T`` is a finite 4×4 rigid transform (orthonormal rotation, det +1)."""
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return (np.allclose(R.T @ R, np.eye(3), atol=tol) and abs(np.linalg.det(R) - 1) < tol
            and np.allclose(T[3], [0, 0, 0, 1], atol=1e-9))


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals; (0, 0, 1) for vertices on no (or degenerate) faces."""
    v = np.asarray(vertices, dtype=np.float64)
    tri = v[faces]
    face_normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])  # length = 2 × area
    normals = np.zeros_like(v)
    for corner in range(3):
        np.add.at(normals, faces[:, corner], face_normals)
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.where(length > 1e-20, normals / np.maximum(length, 1e-20), [0.0, 0.0, 1.0])
    return normals.astype(np.float32)

"""Random table-top scenes matched to the LM-O test poses (pure numpy; no rendering).

World frame: table plane z = 0, z up, metres. Objects rest on the table (mostly upright, some
fallen over), the camera looks at the clutter from 0.45-1.35 m at elevation 5-88 degrees and any
azimuth, which puts the objects at about 0.35-1.5 m, as in the real test set.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Placed:
    """One placed mesh: its key, world pose (metres) and a disc radius used against overlaps."""

    key: str
    R_world_from_obj: np.ndarray
    t_world_from_obj_m: np.ndarray


@dataclass(frozen=True)
class Camera:
    """World -> camera (OpenCV axes) pose, metres."""

    R_cam_from_world: np.ndarray
    t_cam_from_world_m: np.ndarray


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def rot_axis(axis: np.ndarray, a: float) -> np.ndarray:
    """Rodrigues rotation about a unit axis by angle a (radians)."""
    axis = axis / (np.linalg.norm(axis) + 1e-12)
    Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * Kx + (1 - np.cos(a)) * Kx @ Kx


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """Uniform random rotation (from a random unit quaternion)."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def sample_camera(rng: np.random.Generator, look_at_m: np.ndarray) -> Camera:
    """Camera on a sphere around look_at: distance 0.45-1.35 m, elevation 5-88 deg, roll 12 deg."""
    dist = rng.uniform(0.45, 1.35)
    elev = np.deg2rad(rng.uniform(5.0, 88.0))
    azim = rng.uniform(0, 2 * np.pi)
    centre = look_at_m + dist * np.array(
        [np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim), np.sin(elev)]
    )
    fwd = look_at_m - centre
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, np.array([0, 0, 1.0]))
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    R = np.stack([right, down, fwd])
    R = rot_axis(np.array([0, 0, 1.0]), np.deg2rad(rng.uniform(-12, 12))) @ R
    return Camera(R, -R @ centre)


def rest_on_table(
    R_world_from_obj: np.ndarray, pts_obj_m: np.ndarray, xy: np.ndarray
) -> np.ndarray:
    """Translation that puts the rotated points' lowest point on z = 0 at horizontal position xy."""
    z_min = (pts_obj_m @ R_world_from_obj.T)[:, 2].min()
    return np.array([xy[0], xy[1], -z_min])


def sample_orientation(rng: np.random.Generator) -> np.ndarray:
    """Mostly upright (object z up, small tilt, any yaw), sometimes any orientation (fallen)."""
    if rng.uniform() < 0.75:
        tilt_axis = np.array([*rng.normal(size=2), 0.0])
        tilt = np.deg2rad(abs(rng.normal(0, 8)))
        return rot_axis(tilt_axis, tilt) @ rot_z(rng.uniform(0, 2 * np.pi))
    return random_rotation(rng)


def place_discs(
    rng: np.random.Generator,
    radii: list[float],
    spread_m: float,
    packing: float = 0.6,
    tries: int = 60,
) -> list[np.ndarray | None]:
    """Disc centres (xy, metres) in a disc of radius spread_m, None where there is no room; two
    centres stay more than ``packing * (r1 + r2)`` apart (< 1: the objects touch and occlude
    each other, as in LM-O)."""
    centres: list[np.ndarray] = []
    out: list[np.ndarray | None] = []
    used: list[float] = []
    for r in radii:
        pos = None
        for _ in range(tries):
            cand = rng.uniform(-1, 1, size=2) * spread_m
            if np.linalg.norm(cand) > spread_m:
                continue
            if all(
                np.linalg.norm(cand - c) > packing * (r + rc)
                for c, rc in zip(centres, used, strict=True)
            ):
                pos = cand
                break
        out.append(pos)
        if pos is not None:
            centres.append(pos)
            used.append(r)
    return out


def primitive_mesh(
    kind: str, size_m: np.ndarray, segments: int = 16
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Distractor mesh centred at 0 in metres: 'box' or 'sphere' (ellipsoid) or 'cylinder'.

    Returns (pts [V,3], faces [F,3], normals [V,3]).
    """
    if kind == "box":
        pts, faces, normals = [], [], []
        for axis in range(3):
            for sign in (-1.0, 1.0):
                n = np.zeros(3)
                n[axis] = sign
                u, v = [a for a in range(3) if a != axis]
                base = len(pts)
                for du, dv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                    p = np.zeros(3)
                    p[axis] = sign
                    p[u], p[v] = du, dv
                    pts.append(p * size_m / 2)
                    normals.append(n)
                faces += [[base, base + 1, base + 2], [base, base + 2, base + 3]]
        return np.array(pts), np.array(faces), np.array(normals)
    th = np.linspace(0, np.pi, segments + 1)
    ph = np.linspace(0, 2 * np.pi, 2 * segments + 1)
    T, Pp = np.meshgrid(th, ph, indexing="ij")
    if kind == "sphere":
        unit = np.stack([np.sin(T) * np.cos(Pp), np.sin(T) * np.sin(Pp), np.cos(T)], -1)
        normals = unit / np.maximum(size_m, 1e-6)
    else:  # cylinder, z axis
        z = np.clip(np.cos(T) * 1.6, -1, 1)
        unit = np.stack([np.cos(Pp) * (np.abs(z) < 1), np.sin(Pp) * (np.abs(z) < 1), z], -1)
        normals = np.stack([np.cos(Pp), np.sin(Pp), np.zeros_like(T)], -1)
        normals[np.abs(z) >= 1] = [0, 0, 1]
        normals[z <= -1] = [0, 0, -1]
    pts = (unit * size_m / 2).reshape(-1, 3)
    normals = normals.reshape(-1, 3)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True) + 1e-12
    cols = 2 * segments + 1
    faces = []
    for i in range(segments):
        for j in range(2 * segments):
            a = i * cols + j
            b = a + cols
            faces += [[a, b, a + 1], [a + 1, b, b + 1]]
    return pts, np.array(faces), normals

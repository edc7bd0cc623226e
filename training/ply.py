"""Minimal PLY reader (ASCII and binary little-endian) for the BOP object meshes."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

_PLY_DTYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh in the object frame.

    pts_obj_mm: float32 [V,3]; normals: float32 [V,3] (zeros when absent);
    colors: float32 [V,3] in 0..1 (0.7 grey when absent); faces: int32 [F,3].
    """

    pts_obj_mm: np.ndarray
    normals: np.ndarray
    colors: np.ndarray
    faces: np.ndarray


def read_ply(path: str | Path) -> Mesh:
    """Read a triangle mesh (x, y, z [, nx, ny, nz] [, red, green, blue [, alpha]])."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header") + len(b"end_header")
    end = data.index(b"\n", end) + 1
    header = data[:end].decode("ascii").splitlines()
    fmt = ""
    elements: list[tuple[str, int, list[tuple[str, str, str | None]]]] = []
    for line in header:
        tok = line.split()
        if not tok:
            continue
        if tok[0] == "format":
            fmt = tok[1]
        elif tok[0] == "element":
            elements.append((tok[1], int(tok[2]), []))
        elif tok[0] == "property":
            if tok[1] == "list":
                elements[-1][2].append((tok[4], tok[3], tok[2]))
            else:
                elements[-1][2].append((tok[2], tok[1], None))
    body = data[end:]
    vert: dict[str, np.ndarray] = {}
    faces = np.zeros((0, 3), np.int32)
    if fmt == "ascii":
        lines = body.decode("ascii").split("\n")
        pos = 0
        for name, count, props in elements:
            rows = lines[pos:pos + count]
            pos += count
            if name == "vertex":
                arr = np.array([r.split() for r in rows], dtype=np.float64)
                for i, (pname, _, _) in enumerate(props):
                    vert[pname] = arr[:, i]
            elif name == "face":
                faces = np.array([r.split()[1:4] for r in rows], dtype=np.int32)
    elif fmt == "binary_little_endian":
        offset = 0
        for name, count, props in elements:
            if name == "vertex":
                dt = np.dtype([(p, "<" + _PLY_DTYPES[t]) for p, t, _ in props])
                arr = np.frombuffer(body, dtype=dt, count=count, offset=offset)
                offset += dt.itemsize * count
                for pname, _, _ in props:
                    vert[pname] = arr[pname].astype(np.float64)
            elif name == "face":
                (pname, t, lt) = props[0]
                if len(props) != 1 or lt is None:
                    raise ValueError(f"{path}: unsupported face properties")
                dt = np.dtype([("n", "<" + _PLY_DTYPES[lt]), ("i", "<" + _PLY_DTYPES[t], (3,))])
                arr = np.frombuffer(body, dtype=dt, count=count, offset=offset)
                if np.any(arr["n"] != 3):
                    raise ValueError(f"{path}: only triangle meshes are supported")
                faces = arr["i"].astype(np.int32)
                offset += dt.itemsize * count
    else:
        raise ValueError(f"{path}: unsupported PLY format {fmt!r}")
    pts = np.stack([vert["x"], vert["y"], vert["z"]], 1).astype(np.float32)
    if "nx" in vert:
        normals = np.stack([vert["nx"], vert["ny"], vert["nz"]], 1).astype(np.float32)
    else:
        normals = np.zeros_like(pts)
    if "red" in vert:
        colors = np.stack([vert["red"], vert["green"], vert["blue"]], 1).astype(np.float32) / 255.0
    else:
        colors = np.full_like(pts, 0.7)
    return Mesh(pts, normals, colors, faces)


def vertex_normals(pts: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted vertex normals, float32 [V,3] unit length."""
    tri = pts[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n = np.zeros_like(pts, dtype=np.float64)
    for k in range(3):
        np.add.at(n, faces[:, k], fn)
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    return n.astype(np.float32)

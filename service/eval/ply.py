"""PLY mesh reading for BOP object models (ASCII and binary, little or big endian).

Reads the ``vertex`` element's ``x, y, z`` (and ``nx, ny, nz`` and ``red, green, blue`` when
present) and the ``face`` element's vertex-index list (polygons are fan-triangulated); other
elements and properties are parsed and dropped. BOP models are in millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from service.errors import InputError

__all__ = ["PlyMesh", "load_ply"]

_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}


@dataclass(frozen=True)
class PlyMesh:
    """A triangle mesh: ``vertices_mm`` (N, 3) float64 in the object frame, ``faces`` (F, 3)
    int64 vertex indices, ``colors`` (N, 3) uint8 RGB or None, ``normals`` (N, 3) float64
    vertex normals as stored (object frame) or None."""

    vertices_mm: NDArray[np.float64]
    faces: NDArray[np.int64]
    colors: NDArray[np.uint8] | None = None
    normals: NDArray[np.float64] | None = None


@dataclass
class _Element:
    name: str
    count: int
    props: list[tuple[str, str, str | None]]  # (name, value dtype, list-count dtype or None)


def _parse_header(f: object, path: Path) -> tuple[str, list[_Element]]:
    lines: list[str] = []
    while True:
        raw = f.readline()  # type: ignore[attr-defined]
        if not raw:
            raise InputError(f"{path}: PLY header has no end_header")
        line = raw.decode("ascii", errors="replace").strip()
        if line == "end_header":
            break
        lines.append(line)
    if not lines or lines[0] != "ply":
        raise InputError(f"{path}: not a PLY file")
    fmt = ""
    elements: list[_Element] = []
    for line in lines[1:]:
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format":
            fmt = tok[1]
        elif tok[0] == "element":
            elements.append(_Element(tok[1], int(tok[2]), []))
        elif tok[0] == "property" and elements:
            try:
                if tok[1] == "list":
                    elements[-1].props.append((tok[4], _PLY_TYPES[tok[3]], _PLY_TYPES[tok[2]]))
                else:
                    elements[-1].props.append((tok[2], _PLY_TYPES[tok[1]], None))
            except (KeyError, IndexError) as exc:
                raise InputError(f"{path}: bad PLY property line {line!r}") from exc
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise InputError(f"{path}: unsupported PLY format {fmt!r}")
    return fmt, elements


def _read_binary(
    buf: bytes, pos: int, el: _Element, endian: str
) -> tuple[dict[str, np.ndarray], int]:
    lists = [p for p in el.props if p[2] is not None]
    if not lists:
        dt = np.dtype([(n, endian + t) for n, t, _ in el.props])
        arr = np.frombuffer(buf, dtype=dt, count=el.count, offset=pos)
        return {n: arr[n] for n, _, _ in el.props}, pos + dt.itemsize * el.count
    # Fast path: one list property of triangles (the usual face element).
    if len(el.props) == 1:
        name, vt, ct = el.props[0]
        dt = np.dtype([("n", endian + str(ct)), ("v", endian + vt, (3,))])
        end = pos + dt.itemsize * el.count
        if end <= len(buf):
            arr = np.frombuffer(buf, dtype=dt, count=el.count, offset=pos)
            if np.all(arr["n"] == 3):
                return {name: arr["v"].astype(np.int64)}, end
    out: dict[str, list[object]] = {n: [] for n, _, _ in el.props}
    for _ in range(el.count):
        for n, vt, ct in el.props:
            if ct is None:
                v = np.frombuffer(buf, dtype=endian + vt, count=1, offset=pos)
                pos += v.itemsize
                out[n].append(v[0])
            else:
                c = np.frombuffer(buf, dtype=endian + ct, count=1, offset=pos)
                pos += c.itemsize
                vals = np.frombuffer(buf, dtype=endian + vt, count=int(c[0]), offset=pos)
                pos += vals.itemsize * int(c[0])
                out[n].append(vals.astype(np.int64))
    return {n: _as_array(v) for n, v in out.items()}, pos


def _as_array(values: list[object]) -> np.ndarray:
    try:
        return np.asarray(values)
    except ValueError:
        arr = np.empty(len(values), dtype=object)
        arr[:] = values
        return arr


def _read_ascii(lines: list[bytes], pos: int, el: _Element) -> tuple[dict[str, np.ndarray], int]:
    rows = [ln.split() for ln in lines[pos : pos + el.count]]
    if len(rows) != el.count:
        raise InputError(f"PLY element {el.name!r} is truncated")
    try:
        if all(ct is None for _, _, ct in el.props):
            # Fast path: a table of scalars (the vertex element).
            table = np.array(rows, dtype=np.float64).reshape(el.count, len(el.props))
            return {n: table[:, k] for k, (n, _, _) in enumerate(el.props)}, pos + el.count
        name, vt0, _ = el.props[0]
        if len(el.props) == 1 and not vt0.startswith("f") and len({len(r) for r in rows}) == 1:
            # Fast path: one integer list of a fixed length (the face element of a triangle mesh).
            ints = np.array(rows, dtype=np.int64).reshape(el.count, -1)
            if np.all(ints[:, 0] == ints.shape[1] - 1):
                return {name: ints[:, 1:]}, pos + el.count
        out: dict[str, list[object]] = {n: [] for n, _, _ in el.props}
        for row in rows:
            i = 0
            for n, vt, ct in el.props:
                if ct is None:
                    out[n].append(float(row[i]))
                    i += 1
                else:
                    c = int(row[i])
                    vals = row[i + 1 : i + 1 + c]
                    kind = np.float64 if vt.startswith("f") else np.int64
                    out[n].append(np.array([kind(float(x)) for x in vals], dtype=kind))
                    i += 1 + c
    except (ValueError, IndexError) as exc:
        raise InputError(f"PLY element {el.name!r} has a malformed row ({exc})") from exc
    return {n: _as_array(v) for n, v in out.items()}, pos + el.count


def _triangulate(polys: np.ndarray) -> NDArray[np.int64]:
    if polys.dtype != object and polys.ndim == 2 and polys.shape[1] == 3:
        return polys.astype(np.int64)
    tris = [[p[0], p[k], p[k + 1]] for p in polys for k in range(1, len(p) - 1)]
    return np.asarray(tris, dtype=np.int64).reshape(-1, 3)


def load_ply(path: str | Path) -> PlyMesh:
    """Read a PLY mesh; raises InputError when the file is not a readable PLY with x, y, z."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            fmt, elements = _parse_header(f, path)
            body = f.read()
    except OSError as exc:
        raise InputError(f"{path}: cannot read PLY ({exc})") from exc
    data: dict[str, dict[str, np.ndarray]] = {}
    if fmt == "ascii":
        lines = [ln for ln in body.splitlines() if ln.strip()]
        pos = 0
        for el in elements:
            data[el.name], pos = _read_ascii(lines, pos, el)
    else:
        endian = "<" if fmt == "binary_little_endian" else ">"
        pos = 0
        for el in elements:
            try:
                data[el.name], pos = _read_binary(body, pos, el, endian)
            except ValueError as exc:
                raise InputError(f"{path}: PLY element {el.name!r} is truncated") from exc
    vert = data.get("vertex", {})
    if not all(k in vert for k in ("x", "y", "z")):
        raise InputError(f"{path}: PLY has no vertex x, y, z")
    vertices = np.stack([vert["x"], vert["y"], vert["z"]], axis=1).astype(np.float64)
    colors = None
    if all(k in vert for k in ("red", "green", "blue")):
        colors = np.stack([vert["red"], vert["green"], vert["blue"]], axis=1).astype(np.uint8)
    normals = None
    if all(k in vert for k in ("nx", "ny", "nz")):
        normals = np.stack([vert["nx"], vert["ny"], vert["nz"]], axis=1).astype(np.float64)
    face = data.get("face", {})
    idx = face.get("vertex_indices", face.get("vertex_index"))
    faces = _triangulate(idx) if idx is not None and len(idx) else np.zeros((0, 3), np.int64)
    if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise InputError(f"{path}: PLY face index out of range")
    return PlyMesh(vertices_mm=vertices, faces=faces, colors=colors, normals=normals)

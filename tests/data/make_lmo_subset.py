"""Write tests/data/lmo/: the small copy of the LM-O object data that the tests read.

    .venv/bin/python tests/data/make_lmo_subset.py [--src ../shared/data/lmo] [--out tests/data/lmo]

``camera.json`` and both ``models_info.json`` are copied verbatim. Every mesh is decimated by
vertex clustering on a grid sized for about ``--vertices`` vertices: each occupied cell keeps one
of its own vertices (the lowest-numbered one, or the object's extreme vertex along an axis when
the cell holds one, so the mesh's extent, and models_info's box, still hold exactly), faces are
remapped and the collapsed and repeated ones dropped. The BOP file formats are kept:
``models/`` ASCII with normals and RGBA (the kept vertices' original lines, verbatim),
``models_eval/`` binary little-endian ``x y z``.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import numpy as np

from service.eval.ply import load_ply

REPO = Path(__file__).resolve().parents[2]
OBJ_IDS = (1, 5, 6, 8, 9, 10, 11, 12)
COMMENT = "comment decimated for tests by tests/data/make_lmo_subset.py"


def cluster(pts: np.ndarray, cell_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """(kept vertex indices (K,) ascending, cluster index in 0..K-1 of every vertex (V,))."""
    keys = np.floor((pts - pts.min(axis=0)) / cell_mm).astype(np.int64)
    _, first, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    rep = first.copy()
    for axis in range(3):
        for i in (int(np.argmin(pts[:, axis])), int(np.argmax(pts[:, axis]))):
            rep[inverse[i]] = i
    order = np.argsort(rep)
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return rep[order], rank[inverse.reshape(-1)]


def decimate(pts: np.ndarray, faces: np.ndarray, target: int) -> tuple[np.ndarray, np.ndarray]:
    """(kept vertex indices, remapped faces) with about ``target`` vertices."""
    lo, hi = 0.1, float(np.ptp(pts, axis=0).max())
    for _ in range(40):  # bisect the cell size on the vertex count
        mid = (lo + hi) / 2
        if len(cluster(pts, mid)[0]) > target:
            lo = mid
        else:
            hi = mid
    keep, cid = cluster(pts, hi)
    f = cid[faces]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
    return keep, f[np.sort(first)]


def write_ascii(src: Path, dst: Path, target: int) -> None:
    """Decimate an ASCII BOP model, copying the kept vertices' lines verbatim."""
    mesh = load_ply(src)
    keep, faces = decimate(mesh.vertices_mm, mesh.faces, target)
    lines = src.read_text().splitlines()
    end = lines.index("end_header")
    header = []
    for line in lines[: end + 1]:
        if line.startswith("element vertex"):
            line = f"element vertex {len(keep)}"
        elif line.startswith("element face"):
            line = f"element face {len(faces)}"
        header.append(line)
        if line.startswith("format"):
            header.append(COMMENT)
    body = lines[end + 1 :]
    verts = [body[i].rstrip() for i in keep]
    tris = [f"3 {a} {b} {c}" for a, b, c in faces]
    dst.write_text("\n".join(header + verts + tris) + "\n")


def write_binary(src: Path, dst: Path, target: int) -> None:
    """Decimate a binary ``x y z`` BOP model (models_eval) into the same format."""
    mesh = load_ply(src)
    keep, faces = decimate(mesh.vertices_mm, mesh.faces, target)
    header = "\n".join(
        [
            "ply",
            "format binary_little_endian 1.0",
            COMMENT,
            f"element vertex {len(keep)}",
            "property float x",
            "property float y",
            "property float z",
            f"element face {len(faces)}",
            "property list uchar int vertex_indices",
            "end_header",
        ]
    )
    face_dt = np.dtype([("n", "u1"), ("v", "<i4", (3,))])
    rec = np.empty(len(faces), face_dt)
    rec["n"], rec["v"] = 3, faces
    data = mesh.vertices_mm[keep].astype("<f4").tobytes() + rec.tobytes()
    dst.write_bytes(header.encode("ascii") + b"\n" + data)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--src", type=Path, default=REPO.parent / "shared" / "data" / "lmo")
    ap.add_argument("--out", type=Path, default=REPO / "tests" / "data" / "lmo")
    ap.add_argument("--vertices", type=int, default=300, help="about this many per mesh")
    a = ap.parse_args(argv)
    for sub in ("models", "models_eval"):
        (a.out / sub).mkdir(parents=True, exist_ok=True)
        shutil.copyfile(a.src / sub / "models_info.json", a.out / sub / "models_info.json")
    shutil.copyfile(a.src / "camera.json", a.out / "camera.json")
    for o in OBJ_IDS:
        name = f"obj_{o:06d}.ply"
        write_ascii(a.src / "models" / name, a.out / "models" / name, a.vertices)
        write_binary(a.src / "models_eval" / name, a.out / "models_eval" / name, a.vertices)
    total = sum(p.stat().st_size for p in a.out.rglob("*") if p.is_file())
    print(f"{a.out}: {total / 1e3:.0f} kB")


if __name__ == "__main__":
    main()

"""Check the image's answer to the README's example request (standard library only).

    python3 check_response.py RESPONSE.json examples/gt.json

The bundled models find most objects of ``scene.jpg``; this checks the response's shape, that
every pose is a proper rotation with a translation in front of the camera (the weaker poses of
the shipped models may be far off in depth), and that the duck of the README's example is found
near its ground truth (the README's response has it about 4 cm off).
"""

from __future__ import annotations

import json
import math
import sys

MIN_POSES = 3
DUCK_WITHIN_M = 0.10


def _det3(R: list[list[float]]) -> float:
    return (
        R[0][0] * (R[1][1] * R[2][2] - R[1][2] * R[2][1])
        - R[0][1] * (R[1][0] * R[2][2] - R[1][2] * R[2][0])
        + R[0][2] * (R[1][0] * R[2][1] - R[1][1] * R[2][0])
    )


def check(response: dict, gt: dict) -> list[str]:
    problems = []
    if response.get("pipeline", {}).get("name") != "lmo-rgb":
        problems.append(f"pipeline {response.get('pipeline')!r}, expected lmo-rgb")
    if response.get("image") != {"width": 640, "height": 480}:
        problems.append(f"image {response.get('image')!r}")
    poses = response.get("poses", [])
    if len(poses) < MIN_POSES:
        problems.append(f"{len(poses)} poses, expected at least {MIN_POSES}")
    for p in poses:
        R, t = p["rotation"], p["translation_m"]
        if abs(_det3(R) - 1.0) > 1e-3 or not t[2] > 0.0:
            problems.append(f"{p['object_name']}: det R = {_det3(R):.4f}, t = {t}")
    truth = {o["name"]: o for o in gt["frames"]["scene.jpg"]["objects"]}
    duck = next((p for p in poses if p["object_name"] == "duck"), None)
    if duck is None:
        problems.append("the duck was not found")
    else:
        t_gt = [v / 1000.0 for v in truth["duck"]["t_mm"]]
        off = math.dist(duck["translation_m"], t_gt)
        if off > DUCK_WITHIN_M:
            problems.append(f"the duck is {off:.3f} m from its ground truth")
    if "total" not in response.get("timings_ms", {}):
        problems.append("no timings_ms.total")
    return problems


def main() -> int:
    with open(sys.argv[1], encoding="utf-8") as f:
        response = json.load(f)
    with open(sys.argv[2], encoding="utf-8") as f:
        gt = json.load(f)
    problems = check(response, gt)
    for line in problems:
        print(f"[image] FAILED: {line}", file=sys.stderr)
    if not problems:
        names = ", ".join(p["object_name"] for p in response["poses"])
        ms = response["timings_ms"]["total"]
        print(f"[image] {len(response['poses'])} poses ({names}) in {ms:.0f} ms", file=sys.stderr)
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())

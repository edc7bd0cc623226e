"""The geometry core's compiled kernels (:mod:`~service.geometry._jit`), warmed up together:
what the service's start-up and the container image's build run, so that no request pays a
compilation."""

from __future__ import annotations

from service.geometry import (
    backproject,
    icp,
    pnp_kernels,
    pose_record,
    rigid,
    visibility,
    voting,
)

__all__ = ["warm_up"]


def warm_up() -> None:
    """Compile, or load from numba's cache, every kernel of the PnP solvers, the depth
    back-projection, the depth-image ICP and its visibility test, the rigid RANSAC's scoring,
    PVNet's vote counting and the pose record, for the argument types the service passes."""
    pnp_kernels.warm_up()
    backproject.warm_up()
    icp.warm_up()
    voting.warm_up()
    pose_record.warm_up()
    rigid.warm_up()
    visibility.warm_up()

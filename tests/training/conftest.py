"""Fixtures of the training tests. The only skips: the [train] extra's moderngl/glcontext, or no
headless EGL context (Mesa's libEGL) to render with; each says which."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest


@pytest.fixture(scope="session")
def egl_renderer_factory() -> Callable[[int, int, np.ndarray], Any]:
    """A callable making training.render.Renderer objects; skips when moderngl/EGL is missing."""
    reason = "needs the [train] extra (pip install -e '.[train]') for headless rendering"
    pytest.importorskip("moderngl", reason=f"moderngl not installed: {reason}")
    pytest.importorskip("glcontext", reason=f"glcontext not installed: {reason}")
    from training.render import Renderer

    def make(width: int, height: int, K: np.ndarray) -> Renderer:
        try:
            return Renderer(width, height, K)
        except Exception as exc:  # noqa: BLE001 - no EGL display/driver: skip, don't fail
            pytest.skip(
                f"no headless EGL context ({exc}); install Mesa's EGL: apt-get install libegl1 "
                "libegl-mesa0 libgl1 libgl1-mesa-dri"
            )

    return make

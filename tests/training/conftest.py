"""Fixtures of the training tests: skip cleanly where the [train] extra or EGL is missing."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def egl_renderer_factory():
    """A callable making training.render.Renderer objects; skips when moderngl/EGL is missing."""
    pytest.importorskip("moderngl")
    pytest.importorskip("glcontext")
    from training.render import Renderer

    def make(width, height, K):
        try:
            return Renderer(width, height, K)
        except Exception as exc:  # noqa: BLE001 - no EGL display/driver: skip, don't fail
            pytest.skip(f"no headless EGL context: {exc}")

    return make

"""The demo page: one self-contained HTML file (``static/demo.html``) that calls the pose API.

``GET /demo`` serves it (``/`` redirects there) unless ``demo.enabled`` is off. The page has no
build step and loads nothing from elsewhere: its script and style are inline, allowed by their
hashes in the Content-Security-Policy, and the only requests it makes are to ``/v1/models`` and
``/v1/pose`` of this service, with the API key the user pastes (the page itself is public).
"""

from __future__ import annotations

import base64
import functools
import hashlib
import json
import re
from importlib import resources

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse, RedirectResponse, Response
from starlette.exceptions import HTTPException as StarletteHTTPException

router = APIRouter(include_in_schema=False)

PAGE_PATH = "/demo"
_CONFIG_SLOT = "__DEMO_CONFIG__"


@functools.cache
def _page() -> tuple[str, str]:
    """The page's template and its Content-Security-Policy (hashes of the inline code)."""
    html = resources.files("service.api").joinpath("static/demo.html").read_text("utf-8")

    def hashes(tag: str) -> str:
        # the JSON data block is not a script: it needs no hash, and it is filled in per request
        blocks = re.findall(rf"<{tag}>(.*?)</{tag}>", html, flags=re.S)
        digests = (base64.b64encode(hashlib.sha256(b.encode()).digest()).decode() for b in blocks)
        return " ".join(f"'sha256-{d}'" for d in digests)

    csp = (
        f"default-src 'none'; script-src {hashes('script')}; style-src {hashes('style')}; "
        "connect-src 'self'; img-src 'self' blob: data:; base-uri 'none'; form-action 'none'; "
        "frame-ancestors 'none'"
    )
    return html, csp


def _enabled(request: Request) -> None:
    if not request.app.state.settings.demo.enabled:
        raise StarletteHTTPException(404, "the demo page is turned off (demo.enabled)")


@router.get("/")
async def root(request: Request) -> Response:
    _enabled(request)
    return RedirectResponse(PAGE_PATH)


@router.get(PAGE_PATH)
async def demo_page(request: Request) -> HTMLResponse:
    _enabled(request)
    html, csp = _page()
    config = {"camera": request.app.state.settings.demo.camera.model_dump()}
    # "<" escaped: nothing in the data can close the <script> block it sits in
    data = json.dumps(config).replace("<", "\\u003c")
    return HTMLResponse(
        html.replace(_CONFIG_SLOT, data),
        headers={
            "Content-Security-Policy": csp,
            "X-Content-Type-Options": "nosniff",
            "Referrer-Policy": "no-referrer",
            "Cache-Control": "no-cache",
        },
    )

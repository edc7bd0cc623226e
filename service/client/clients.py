"""``SextantClient`` (blocking) and ``AsyncSextantClient``: one connection pool each.

The two differ only in ``await``; what they send and how they read the answer is shared here
(``_pose_post``, ``_checked``), so a request option or a response field is added once.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import TracebackType
from typing import Any, Self, Unpack

import httpx

from .encoding import ImageInput, PoseRequestOptions, encode_pose_request
from .problems import is_ready, raise_for_problem
from .results import PoseResult, parse_pose_response

_ExcInfo = type[BaseException] | BaseException | TracebackType | None


def _pool(base_url: str, api_key: str | None, timeout_s: float) -> dict[str, Any]:
    headers = {"Authorization": f"Bearer {api_key}"} if api_key else {}
    return {"base_url": base_url, "headers": headers, "timeout": timeout_s}


def _pose_post(
    rgb: ImageInput, depth: ImageInput | None, camera: Any, options: PoseRequestOptions
) -> dict[str, Any]:
    """The keyword arguments of ``post`` for a pose request: the multipart body, its type."""
    body, ctype = encode_pose_request(rgb, depth, camera=camera, **options)
    return {"content": body, "headers": {"Content-Type": ctype}}


def _checked(response: httpx.Response) -> httpx.Response:
    raise_for_problem(response)
    return response


class SextantClient:
    """Blocking client; one connection pool, closed by ``close()`` or the ``with`` block."""

    def __init__(
        self,
        base_url: str,
        *,
        api_key: str | None = None,
        timeout_s: float = 30.0,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        self._http = httpx.Client(**_pool(base_url, api_key, timeout_s), transport=transport)

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: _ExcInfo) -> None:
        self.close()

    def close(self) -> None:
        self._http.close()

    def _post_pose(
        self,
        path: str,
        rgb: ImageInput,
        depth: ImageInput | None,
        camera: Any,
        options: PoseRequestOptions,
    ) -> httpx.Response:
        return _checked(self._http.post(path, **_pose_post(rgb, depth, camera, options)))

    def estimate(
        self,
        rgb: ImageInput,
        depth: ImageInput | None = None,
        *,
        camera: Mapping[str, Any] | Any,
        **options: Unpack[PoseRequestOptions],
    ) -> PoseResult:
        """POST /v1/pose; the poses of the objects seen in ``rgb`` (and aligned ``depth``).

        Options: ``pipeline``, ``objects``, ``min_confidence``, ``max_detections``, ``refine``,
        ``timeout_ms`` (see ``PoseRequestOptions``).
        """
        response = self._post_pose("/v1/pose", rgb, depth, camera, options)
        return parse_pose_response(response.json())

    def render(
        self,
        rgb: ImageInput,
        depth: ImageInput | None = None,
        *,
        camera: Mapping[str, Any] | Any,
        **options: Unpack[PoseRequestOptions],
    ) -> bytes:
        """POST /v1/pose/render; a PNG of the image with the poses drawn."""
        return self._post_pose("/v1/pose/render", rgb, depth, camera, options).content

    def models(self) -> dict[str, Any]:
        """GET /v1/models: the pipelines, their models, batching settings and objects."""
        return _checked(self._http.get("/v1/models")).json()

    def health(self) -> bool:
        """GET /healthz: True when the process answers."""
        _checked(self._http.get("/healthz"))
        return True

    def ready(self) -> bool:
        """GET /readyz: True once the models are warmed up, False while warming up (503)."""
        return is_ready(self._http.get("/readyz"))


class AsyncSextantClient:
    """The same API as ``SextantClient`` with ``await``; use ``async with``."""

    def __init__(
        self,
        base_url: str,
        *,
        api_key: str | None = None,
        timeout_s: float = 30.0,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        self._http = httpx.AsyncClient(**_pool(base_url, api_key, timeout_s), transport=transport)

    async def __aenter__(self) -> Self:
        return self

    async def __aexit__(self, *exc: _ExcInfo) -> None:
        await self.aclose()

    async def aclose(self) -> None:
        await self._http.aclose()

    async def _post_pose(
        self,
        path: str,
        rgb: ImageInput,
        depth: ImageInput | None,
        camera: Any,
        options: PoseRequestOptions,
    ) -> httpx.Response:
        return _checked(await self._http.post(path, **_pose_post(rgb, depth, camera, options)))

    async def estimate(
        self,
        rgb: ImageInput,
        depth: ImageInput | None = None,
        *,
        camera: Mapping[str, Any] | Any,
        **options: Unpack[PoseRequestOptions],
    ) -> PoseResult:
        """POST /v1/pose; see ``SextantClient.estimate``."""
        response = await self._post_pose("/v1/pose", rgb, depth, camera, options)
        return parse_pose_response(response.json())

    async def render(
        self,
        rgb: ImageInput,
        depth: ImageInput | None = None,
        *,
        camera: Mapping[str, Any] | Any,
        **options: Unpack[PoseRequestOptions],
    ) -> bytes:
        """POST /v1/pose/render; see ``SextantClient.render``."""
        return (await self._post_pose("/v1/pose/render", rgb, depth, camera, options)).content

    async def models(self) -> dict[str, Any]:
        return _checked(await self._http.get("/v1/models")).json()

    async def health(self) -> bool:
        _checked(await self._http.get("/healthz"))
        return True

    async def ready(self) -> bool:
        return is_ready(await self._http.get("/readyz"))

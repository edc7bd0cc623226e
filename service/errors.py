"""The service's one error hierarchy.

Domain code raises these; only ``service.api.problems`` turns them into HTTP
(RFC 9457 problem responses), walking each class's MRO to find its status.

    SextantError
    ├── InputError                     400  the request's content is unusable
    │   ├── ImageDecodeError           400  an image could not be decoded
    │   ├── CameraError                400  intrinsics missing or insane
    │   ├── DepthError                 400  depth missing, wrong dtype or size
    │   ├── UnsupportedMediaType       415  a content type the API does not take
    │   ├── PayloadTooLarge            413  body or image over a configured limit
    │   ├── UnknownPipeline            404  no pipeline of that name
    │   ├── UnknownModel               404  no store model (or version) of that name (/v2)
    │   ├── ValidationFailed           422  a field breaks the request schema
    │   └── RequestTimeout             408  the body did not arrive within http.body_timeout_s
    ├── FetchError                     400  a URL input could not be fetched
    │   ├── ForbiddenURL               400  scheme or address refused
    │   └── FetchTimeout               504  the remote host was too slow
    ├── StoreError                     500  the model store is invalid
    │   └── ManifestError              500  a manifest field is wrong (names file, field)
    ├── SettingsError                  500  settings that cannot work together (start-up only)
    ├── InferenceError                 500  a model raised or returned bad outputs
    ├── GeometryError                  422  a solver could not produce a pose
    │   ├── DegenerateInput            422  too few / collinear / invalid points
    │   └── SolverFailed               422  the solver ran but did not converge
    ├── Overloaded                     503  a queue or the decode budget is full (retry_after_s)
    │   └── ShuttingDown               503  the server stopped before the request finished
    ├── DeadlineExceeded               504  the request's deadline passed
    ├── ClientDisconnected             499  the client went away (counted, never sent)
    └── Unauthorized                   401  missing or wrong API key

``ShapeError`` is a ``DegenerateInput`` raised by the guards at the top of the
geometry functions when an array has the wrong shape or dtype.

A detail that quotes what the client sent quotes it through :func:`echo`, so that an error never
carries more than a bounded piece of its input back (or into the logs).
"""

from __future__ import annotations

import reprlib

ECHO_LIMIT = 64

_echo_repr = reprlib.Repr()
_echo_repr.maxlevel = 2
_echo_repr.maxtuple = _echo_repr.maxlist = _echo_repr.maxdict = _echo_repr.maxset = 4
_echo_repr.maxstring = _echo_repr.maxother = ECHO_LIMIT
_echo_repr.maxlong = 24


def echo(value: object, limit: int = ECHO_LIMIT) -> str:
    """``value`` as an error detail may quote it: its repr, at most about ``limit`` characters
    (a longer string keeps its start and says how long it was)."""
    if isinstance(value, str):
        if len(value) <= limit:
            return repr(value)
        return f"{value[:limit]!r}... ({len(value)} characters)"
    try:
        text = _echo_repr.repr(value)
    except ValueError:  # an int over the 4,300-digit str() limit
        return f"<{type(value).__name__} too large to show>"
    return text if len(text) <= limit + 8 else text[:limit] + "..."


class SextantError(Exception):
    """Base of every error the service raises on purpose."""

    title = "Sextant error"

    def __init__(self, detail: str, *, field: str | None = None) -> None:
        super().__init__(detail)
        self.detail = detail
        self.field = field


class InputError(SextantError):
    title = "Invalid input"


class ImageDecodeError(InputError):
    title = "Unreadable image"


class CameraError(InputError):
    title = "Invalid camera"


class DepthError(InputError):
    title = "Invalid depth"


class UnsupportedMediaType(InputError):
    title = "Unsupported media type"


class PayloadTooLarge(InputError):
    title = "Payload too large"


class UnknownPipeline(InputError):
    title = "Unknown pipeline"


class UnknownModel(InputError):
    title = "Unknown model"


class ValidationFailed(InputError):
    title = "Validation failed"


class RequestTimeout(InputError):
    title = "Request timeout"


class FetchError(SextantError):
    title = "URL fetch failed"


class ForbiddenURL(FetchError):
    title = "URL refused"


class FetchTimeout(FetchError):
    title = "URL fetch timed out"


class StoreError(SextantError):
    title = "Model store error"


class ManifestError(StoreError):
    title = "Invalid manifest"

    def __init__(self, detail: str, *, path: str, field: str | None = None) -> None:
        where = f"{path}: {field}: " if field else f"{path}: "
        super().__init__(where + detail, field=field)
        self.path = path


class SettingsError(SextantError):
    title = "Settings that cannot work together"


class InferenceError(SextantError):
    title = "Inference failed"


class GeometryError(SextantError):
    title = "Pose could not be solved"


class DegenerateInput(GeometryError):
    title = "Degenerate solver input"


class ShapeError(DegenerateInput):
    title = "Array of wrong shape or dtype"


class SolverFailed(GeometryError):
    title = "Solver failed"


class Overloaded(SextantError):
    title = "Service overloaded"

    def __init__(self, detail: str, *, retry_after_s: int = 1) -> None:
        super().__init__(detail)
        self.retry_after_s = retry_after_s


class ShuttingDown(Overloaded):
    title = "Service shutting down"


class DeadlineExceeded(SextantError):
    title = "Deadline exceeded"


class ClientDisconnected(SextantError):
    title = "Client disconnected"


class Unauthorized(SextantError):
    title = "Unauthorized"

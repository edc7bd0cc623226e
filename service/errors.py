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
    │   └── ValidationFailed           422  a field breaks the request schema
    ├── FetchError                     400  a URL input could not be fetched
    │   ├── ForbiddenURL               400  scheme or address refused
    │   └── FetchTimeout               504  the remote host was too slow
    ├── StoreError                     500  the model store is invalid
    │   └── ManifestError              500  a manifest field is wrong (names file, field)
    ├── InferenceError                 500  a model raised or returned bad outputs
    ├── GeometryError                  422  a solver could not produce a pose
    │   ├── DegenerateInput            422  too few / collinear / invalid points
    │   └── SolverFailed               422  the solver ran but did not converge
    ├── Overloaded                     503  a queue is full (carries retry_after_s)
    ├── DeadlineExceeded               504  the request's deadline passed
    └── Unauthorized                   401  missing or wrong API key

``ShapeError`` is a ``DegenerateInput`` raised by the guards at the top of the
geometry functions when an array has the wrong shape or dtype.
"""

from __future__ import annotations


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


class ValidationFailed(InputError):
    title = "Validation failed"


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


class DeadlineExceeded(SextantError):
    title = "Deadline exceeded"


class Unauthorized(SextantError):
    title = "Unauthorized"

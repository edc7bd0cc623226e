"""Tensors in and out of Open Inference Protocol bodies: JSON ``data`` and the binary extension.

A request body is a JSON header, followed, when the ``Inference-Header-Content-Length`` header
gives the header's length, by the raw bytes of every input whose ``parameters`` carry a
``binary_data_size`` (in input order, row-major, little-endian). A response carries an output as
bytes when it is asked for with ``binary_data: true`` (or the request's ``binary_data_output``).
Everything is checked against the model's manifest; each mistake is an ``InputError`` naming the
tensor. No HTTP types here.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from pydantic import ValidationError

from service.api.kserve_schemas import InferRequest, Parameters
from service.errors import InputError
from service.store.manifest import TensorSpec

# manifest dtype -> the protocol's datatype; the manifests allow no others
DATATYPE_BY_DTYPE = {
    "float32": "FP32",
    "float16": "FP16",
    "int64": "INT64",
    "int32": "INT32",
    "uint8": "UINT8",
}
_NUMPY_BY_DATATYPE = {v: np.dtype(k).newbyteorder("<") for k, v in DATATYPE_BY_DTYPE.items()}
# which JSON numbers a datatype takes: integers need integer data, floats take any number
_KINDS_BY_DATATYPE = {
    "FP32": "biuf",
    "FP16": "biuf",
    "INT64": "biu",
    "INT32": "biu",
    "UINT8": "biu",
}


@dataclass(frozen=True)
class RequestedOutput:
    name: str
    spec: TensorSpec
    binary: bool


def split_body(body: bytes, header_length: str | None) -> tuple[bytes, bytes]:
    """(JSON header, binary tail) of a request body."""
    if header_length is None:
        return body, b""
    if not header_length.isdigit() or not 0 < int(header_length) <= len(body):
        raise InputError(
            f"Inference-Header-Content-Length {header_length!r} is not a length within the "
            f"{len(body)}-byte body",
            field="Inference-Header-Content-Length",
        )
    n = int(header_length)
    return body[:n], body[n:]


def parse_request(header: bytes) -> InferRequest:
    try:
        raw = json.loads(header)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"the inference request is not JSON ({exc})") from None
    try:
        return InferRequest.model_validate(raw)
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err["loc"]) or "request"
        raise InputError(f"{where}: {err['msg']}", field=where) from None


def _check_shape(name: str, shape: Sequence[int], spec: TensorSpec) -> None:
    if len(shape) != len(spec.shape):
        raise InputError(
            f"input {name!r} has shape {list(shape)}; the model takes rank {len(spec.shape)} "
            f"{spec.shape}",
            field=name,
        )
    for axis, (have, want) in enumerate(zip(shape, spec.shape, strict=True)):
        if have < 1 or (want != -1 and have != want):
            raise InputError(
                f"input {name!r} has shape {list(shape)}; the model takes {spec.shape} "
                f"(axis {axis} differs)",
                field=name,
            )


def _from_json(name: str, data: list[Any], datatype: str, shape: list[int]) -> np.ndarray:
    try:
        arr = np.asarray(data)
    except ValueError:
        raise InputError(f"input {name!r}: data is not a rectangular array", field=name) from None
    if arr.size != math.prod(shape):
        raise InputError(
            f"input {name!r}: {arr.size} values for shape {shape}", field=name
        ) from None
    if arr.size and arr.dtype.kind not in _KINDS_BY_DATATYPE[datatype]:
        raise InputError(f"input {name!r}: data holds non-{datatype} values", field=name)
    target = _NUMPY_BY_DATATYPE[datatype]
    if target.kind in "iu" and arr.size:
        info = np.iinfo(target)
        if arr.min() < info.min or arr.max() > info.max:
            raise InputError(f"input {name!r}: values out of the {datatype} range", field=name)
    return arr.astype(target).reshape(shape)


def _binary_size(parameters: Parameters | None) -> int | None:
    size = (parameters or {}).get("binary_data_size")
    if size is None:
        return None
    if isinstance(size, bool) or not isinstance(size, int) or size < 0:
        raise InputError(f"binary_data_size must be a byte count, not {size!r}")
    return size


def decode_inputs(
    req: InferRequest, binary: bytes, specs: Sequence[TensorSpec], model: str
) -> dict[str, np.ndarray]:
    """The request's input tensors, as the manifest declares them (every input exactly once)."""
    by_name = {s.name: s for s in specs}
    arrays: dict[str, np.ndarray] = {}
    offset = 0
    for t in req.inputs:
        spec = by_name.get(t.name)
        if spec is None:
            raise InputError(
                f"model {model!r} has no input {t.name!r} (it takes: {', '.join(by_name)})",
                field=t.name,
            )
        if t.name in arrays:
            raise InputError(f"input {t.name!r} is given twice", field=t.name)
        want = DATATYPE_BY_DTYPE[spec.dtype]
        if t.datatype != want:
            raise InputError(
                f"input {t.name!r} of model {model!r} is {want}, not {t.datatype}", field=t.name
            )
        _check_shape(t.name, t.shape, spec)
        size = _binary_size(t.parameters)
        if (size is None) == (t.data is None):
            raise InputError(
                f"input {t.name!r} needs either data or a binary_data_size, not "
                f"{'both' if size is not None else 'neither'}",
                field=t.name,
            )
        if size is not None:
            dtype = _NUMPY_BY_DATATYPE[want]
            if size != math.prod(t.shape) * dtype.itemsize or offset + size > len(binary):
                raise InputError(
                    f"input {t.name!r}: {size} binary bytes for {want} of shape {t.shape} "
                    f"({len(binary) - offset} left in the body)",
                    field=t.name,
                )
            chunk = binary[offset : offset + size]
            offset += size
            arrays[t.name] = np.frombuffer(chunk, dtype=dtype).reshape(t.shape)
        else:
            arrays[t.name] = _from_json(t.name, t.data or [], want, t.shape)
    if offset != len(binary):
        raise InputError(f"{len(binary) - offset} bytes after the last binary input")
    missing = [n for n in by_name if n not in arrays]
    if missing:
        raise InputError(f"model {model!r} also needs input(s) {', '.join(missing)}")
    batches = {a.shape[0] for a in arrays.values()}
    if len(batches) != 1:
        raise InputError(f"the inputs' batch axes differ: {sorted(batches)}")
    return arrays


def _flag(parameters: Parameters | None, key: str, default: bool) -> bool:
    value = (parameters or {}).get(key, default)
    if not isinstance(value, bool):
        raise InputError(f"parameter {key} must be true or false, not {value!r}", field=key)
    return value


def requested_outputs(
    req: InferRequest, specs: Sequence[TensorSpec], model: str
) -> list[RequestedOutput]:
    """The outputs to return, in the request's order (default: all, the manifest's order)."""
    by_name = {s.name: s for s in specs}
    default_binary = _flag(req.parameters, "binary_data_output", False)
    if req.outputs is None:
        return [RequestedOutput(s.name, s, default_binary) for s in specs]
    chosen = []
    for o in req.outputs:
        if o.name not in by_name:
            raise InputError(
                f"model {model!r} has no output {o.name!r} (it has: {', '.join(by_name)})",
                field=o.name,
            )
        if "classification" in (o.parameters or {}):
            raise InputError("the classification extension is not supported", field=o.name)
        chosen.append(
            RequestedOutput(
                o.name, by_name[o.name], _flag(o.parameters, "binary_data", default_binary)
            )
        )
    return chosen


def timeout_ms(req: InferRequest, default_ms: int, max_ms: int) -> float:
    """The request's deadline: Triton's ``timeout`` parameter (microseconds), capped."""
    value = (req.parameters or {}).get("timeout")
    if value is None:
        return float(default_ms)
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise InputError(f"timeout must be a positive number of microseconds, not {value!r}")
    return min(value / 1000.0, float(max_ms))


def encode_response(
    head: Mapping[str, Any],
    outputs: Sequence[RequestedOutput],
    arrays: Mapping[str, np.ndarray],
) -> tuple[bytes, int | None]:
    """The response body, and the JSON header's length when binary outputs follow it."""
    described = []
    tail = []
    for o in outputs:
        datatype = DATATYPE_BY_DTYPE[o.spec.dtype]
        arr = np.ascontiguousarray(arrays[o.name], dtype=_NUMPY_BY_DATATYPE[datatype])
        entry: dict[str, Any] = {"name": o.name, "datatype": datatype, "shape": list(arr.shape)}
        if o.binary:
            data = arr.tobytes()
            entry["parameters"] = {"binary_data_size": len(data)}
            tail.append(data)
        else:
            entry["data"] = arr.reshape(-1).tolist()
        described.append(entry)
    header = json.dumps({**head, "outputs": described}, separators=(",", ":")).encode()
    if not tail:
        return header, None
    return header + b"".join(tail), len(header)

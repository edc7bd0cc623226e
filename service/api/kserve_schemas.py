"""Pydantic models of the Open Inference Protocol (KServe v2) bodies served under ``/v2``.

Field names follow the protocol (and Triton's extensions) exactly, so that any v2 client, such
as ``tritonclient``, reads them. Requests are strict: a string where a number is due is refused,
never coerced.
"""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field

Parameters = dict[str, str | int | float | bool]


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class V2Error(BaseModel):
    """The protocol's error body (every non-200 answer of a ``/v2`` route but the health
    checks, which answer with the status only)."""

    error: str


class ServerMetadata(BaseModel):
    name: str
    version: str
    extensions: list[str]


class TensorMetadata(BaseModel):
    name: str
    datatype: str = Field(description="FP32, FP16, INT64, INT32 or UINT8")
    shape: list[int] = Field(description="-1: any size (axis 0 is the batch axis)")


class ModelMetadata(BaseModel):
    name: str
    versions: list[str]
    platform: str
    inputs: list[TensorMetadata]
    outputs: list[TensorMetadata]


class ConfigTensor(BaseModel):
    name: str
    data_type: str = Field(description="TYPE_FP32, ...")
    dims: list[int] = Field(description="without the batch axis")


class DynamicBatching(BaseModel):
    max_queue_delay_microseconds: int
    max_queue_size: int


class ModelConfig(BaseModel):
    """The subset of Triton's model configuration that describes a store model."""

    name: str
    platform: str
    backend: str
    max_batch_size: int
    input: list[ConfigTensor]
    output: list[ConfigTensor]
    dynamic_batching: DynamicBatching


class RequestInput(_Request):
    name: str
    shape: list[int] = Field(description="axis 0: the batch, up to the model's max_batch_size")
    datatype: str
    parameters: Parameters | None = Field(
        default=None,
        description="binary_data_size: the tensor's bytes follow the JSON header instead of data",
    )
    data: list[Any] | None = Field(default=None, description="row-major, flat or nested")


class RequestOutput(_Request):
    name: str
    parameters: Parameters | None = Field(
        default=None, description="binary_data: true returns the tensor as raw bytes"
    )


class InferRequest(_Request):
    id: str | None = None
    parameters: Parameters | None = Field(
        default=None,
        description="binary_data_output: the default of every output's binary_data; "
        "timeout: the request's deadline in microseconds",
    )
    inputs: list[RequestInput] = Field(min_length=1)
    outputs: list[RequestOutput] | None = Field(
        default=None, description="the outputs to return (default: all)"
    )


class ResponseOutput(BaseModel):
    name: str
    shape: list[int]
    datatype: str
    parameters: Parameters | None = None
    data: list[Any] | None = None


class InferResponse(BaseModel):
    model_name: str
    model_version: str
    id: str | None = None
    outputs: list[ResponseOutput]


class RepositoryIndexRequest(_Request):
    ready: bool = Field(default=False, description="list only the models that are ready")


class RepositoryModel(BaseModel):
    name: str
    version: str
    state: str = Field(description="READY or UNAVAILABLE")
    reason: str = ""


def inline_schema(model: type[BaseModel]) -> dict[str, Any]:
    """``model``'s JSON Schema with its nested models written in place (for a request body
    documented through ``openapi_extra``, which cannot add components)."""
    schema = model.model_json_schema()
    defs = schema.pop("$defs", {})

    def resolve(node: Any) -> Any:
        if isinstance(node, dict):
            if "$ref" in node:
                return resolve(defs[node["$ref"].rsplit("/", 1)[-1]])
            return {k: resolve(v) for k, v in node.items()}
        if isinstance(node, list):
            return [resolve(v) for v in node]
        return node

    return dict(resolve(schema))

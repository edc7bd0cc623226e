"""Typed settings: one object with a section per component, built at start-up and passed in.

Sources, highest priority first: keyword arguments (the CLI's flags), environment variables
(``SEXTANT_`` prefix, ``__`` between section and field, e.g. ``SEXTANT_LIMITS__MAX_PIXELS``), a
TOML or JSON config file named by ``SEXTANT_CONFIG`` (or ``--config``), then the defaults below.
"""

from __future__ import annotations

import json
import os
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, Field
from pydantic_settings import BaseSettings, SettingsConfigDict

from service.cpus import available_cpus


class OnnxSettings(BaseModel):
    intra_op_threads: int = Field(default_factory=available_cpus, ge=1)
    inter_op_threads: int = Field(default=1, ge=1)
    # whether onnxruntime's intra-op threads busy-wait for work between operators (its
    # "session.intra_op.allow_spinning", on by default in onnxruntime); off here: the detector's
    # and the pose model's pools otherwise spin on the cores that the other model, the crops and
    # the solvers need (c=1 p50 55 vs 88 ms in process, docs/performance-settings.md)
    allow_spinning: bool = False
    # intra-op threads of each CPU model's second session, which runs the calls that overlap
    # another call of the same model (batching.concurrency > 1); 0, or >= intra_op_threads: one
    # session per model. At 8-16 frames in flight 1.18-1.23x the frames/s of one session at a
    # time, while a lone request keeps all the threads (docs/performance-settings.md)
    overlap_intra_op_threads: int = Field(default=1, ge=0)
    # every CPU session allocates from one memory arena for the process instead of one each
    # (an arena keeps its largest batch's memory: the bundled store warmed up, 2.39 -> 1.64 GB)
    shared_arena: bool = True
    # where the models run: cuda and tensorrt need the onnxruntime-gpu build (the `gpu` extra);
    # a provider that onnxruntime does not offer stops the start-up, it never falls back to cpu
    execution_provider: Literal["cpu", "cuda", "tensorrt"] = "cpu"
    # the GPU those two use
    device_id: int = Field(default=0, ge=0)


class BatchingSettings(BaseModel):
    """Batching knobs; ``per_model`` overrides a model manifest's ``batching`` by model name."""

    max_batch_size: int | None = Field(default=None, ge=1)
    max_delay_ms: float | None = Field(default=None, ge=0)
    queue_size: int | None = Field(default=None, ge=1)
    # batches of one model that run at once (None: the manifest's, else 2): while one batch
    # runs the next forms and starts, on the model's second session (onnx.overlap_intra_op_threads)
    concurrency: int | None = Field(default=None, ge=1, le=64)
    per_model: dict[str, dict[str, float]] = Field(default_factory=dict)
    warmup: bool = True


class LimitSettings(BaseModel):
    max_request_bytes: int = Field(default=32 * 1024 * 1024, ge=1024)
    max_pixels: int = Field(default=4096 * 4096, ge=1)
    # decoded images of all requests in flight together (admission by the image headers)
    max_decoded_bytes: int = Field(default=1024 * 1024 * 1024, ge=1024 * 1024)
    max_detections: int = Field(default=50, ge=1)
    default_timeout_ms: int = Field(default=10_000, ge=1)
    max_timeout_ms: int = Field(default=60_000, ge=1)
    model_call_timeout_ms: int = Field(default=30_000, ge=1)


class HttpSettings(BaseModel):
    """The server's guards against slow and idle clients (``service/api/connections.py``)."""

    # from a new connection (or the end of the keep-alive wait) to the end of the headers
    header_timeout_s: float = Field(default=10.0, gt=0)
    # from the end of the headers to the end of the body
    body_timeout_s: float = Field(default=30.0, gt=0)
    # an idle connection between two requests
    keep_alive_timeout_s: float = Field(default=5.0, gt=0)
    # the request line and headers together
    max_header_bytes: int = Field(default=32 * 1024, ge=1024)
    # open connections; past it the longest-waiting one without a request is closed
    max_connections: int = Field(default=512, ge=1)


class FetchSettings(BaseModel):
    connect_timeout_s: float = Field(default=3.0, gt=0)
    read_timeout_s: float = Field(default=10.0, gt=0)
    total_timeout_s: float = Field(default=20.0, gt=0)
    allowed_content_types: list[str] = Field(
        default_factory=lambda: [
            "image/png",
            "image/jpeg",
            "image/jpg",
            "application/octet-stream",
            "application/x-npy",
        ]
    )
    max_bytes: int = Field(default=20 * 1024 * 1024, ge=1)
    max_redirects: int = Field(default=3, ge=0)
    allow_hosts: list[str] = Field(default_factory=list)
    allow_networks: list[str] = Field(default_factory=list)
    # the ports an address allowed only by allow_hosts / allow_networks may be fetched on
    allow_ports: list[int] = Field(default_factory=lambda: [80, 443])


class AuthSettings(BaseModel):
    api_keys: list[str] = Field(default_factory=list)
    api_keys_file: Path | None = None
    protect_metrics: bool = False

    def keys(self) -> list[str]:
        keys = [k for k in self.api_keys if k]
        if self.api_keys_file is not None:
            text = self.api_keys_file.read_text(encoding="utf-8")
            keys += [
                ln.strip() for ln in text.splitlines() if ln.strip() and not ln.startswith("#")
            ]
        return keys


class DemoCamera(BaseModel):
    """Intrinsics the demo page starts with (the bundled examples', examples/camera.json)."""

    fx: float = Field(default=572.4114, gt=0)
    fy: float = Field(default=573.57043, gt=0)
    cx: float = 325.2611
    cy: float = 242.04899
    depth_scale: float = Field(default=1.0, gt=0)


class DemoSettings(BaseModel):
    """The browser demo at ``/demo`` (``service/api/demo.py``); its API calls need a key
    whenever keys are configured."""

    enabled: bool = True
    camera: DemoCamera = Field(default_factory=DemoCamera)


class Settings(BaseSettings):
    model_config = SettingsConfigDict(
        env_prefix="SEXTANT_", env_nested_delimiter="__", extra="forbid"
    )

    host: str = "127.0.0.1"
    port: int = Field(default=8080, ge=0, le=65535)
    store: Path = Path("model_store")
    default_pipeline: str | None = None
    log_level: str = "info"
    cors_origins: list[str] = Field(default_factory=list)
    shutdown_grace_s: float = Field(default=10.0, ge=0)
    onnx: OnnxSettings = Field(default_factory=OnnxSettings)
    batching: BatchingSettings = Field(default_factory=BatchingSettings)
    limits: LimitSettings = Field(default_factory=LimitSettings)
    http: HttpSettings = Field(default_factory=HttpSettings)
    fetch: FetchSettings = Field(default_factory=FetchSettings)
    auth: AuthSettings = Field(default_factory=AuthSettings)
    demo: DemoSettings = Field(default_factory=DemoSettings)

    def conflicts(self) -> list[str]:
        """Limits that cannot work together, each as a sentence (the runtime refuses to start
        on any; it adds those that depend on the store)."""
        lim, fetch, http = self.limits, self.fetch, self.http
        found = []
        if lim.default_timeout_ms > lim.max_timeout_ms:
            found.append(
                f"limits.default_timeout_ms ({lim.default_timeout_ms}) is over "
                f"limits.max_timeout_ms ({lim.max_timeout_ms}): every request without "
                "timeout_ms would be refused"
            )
        if http.body_timeout_s * 1000.0 > lim.max_timeout_ms:
            found.append(
                f"http.body_timeout_s ({http.body_timeout_s:g}) is longer than "
                f"limits.max_timeout_ms ({lim.max_timeout_ms}): a body that slow would always "
                "miss its deadline"
            )
        for name in ("connect_timeout_s", "read_timeout_s"):
            if getattr(fetch, name) > fetch.total_timeout_s:
                found.append(
                    f"fetch.{name} ({getattr(fetch, name):g}) is longer than "
                    f"fetch.total_timeout_s ({fetch.total_timeout_s:g})"
                )
        bad_ports = [p for p in fetch.allow_ports if not 1 <= p <= 65535]
        if bad_ports:
            found.append(f"fetch.allow_ports holds {bad_ports}, not TCP ports (1..65535)")
        return found


def _read_config_file(path: Path) -> dict[str, Any]:
    text = path.read_text(encoding="utf-8")
    if path.suffix == ".json":
        data = json.loads(text)
    else:
        data = tomllib.loads(text)
    if not isinstance(data, dict):
        raise ValueError(f"{path}: the config file must hold a table/object")
    return data


def load_settings(config_file: Path | None = None, **overrides: Any) -> Settings:
    """Build the settings: overrides > env > config file > defaults."""
    path = config_file or (Path(p) if (p := os.environ.get("SEXTANT_CONFIG")) else None)
    file_values = _read_config_file(path) if path is not None else {}
    env_values = Settings().model_dump(exclude_unset=True)
    merged = _deep_merge(_deep_merge(file_values, env_values), overrides)
    return Settings.model_validate(merged) if merged else Settings()


def _deep_merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in top.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out

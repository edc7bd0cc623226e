"""The ``sextant`` command: serve, models check, eval, bench."""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import sys
from pathlib import Path
from typing import Any

from service.errors import SextantError


def _serve(args: argparse.Namespace) -> int:
    import uvicorn

    from service.api.app import create_app
    from service.api.connections import guarded_protocol
    from service.geometry._jit import seed_cache
    from service.logs import configure_logging
    from service.settings import load_settings

    overrides: dict[str, Any] = {
        k: v for k in ("host", "port", "store") if (v := getattr(args, k)) is not None
    }
    settings = load_settings(args.config, **overrides)
    configure_logging(settings.log_level)
    log = logging.getLogger("sextant")
    seed = os.environ.get("SEXTANT_KERNEL_CACHE_SEED")
    if seed and seed_cache(Path(seed)):
        log.info("geometry kernels: numba cache seeded from %s", seed)
    try:
        app = create_app(settings)
    except SextantError as exc:
        log.error("cannot start: %s", exc.detail)
        print(f"sextant: cannot start: {exc.detail}", file=sys.stderr)
        return 2
    rt = app.state.runtime
    url = f"http://{settings.host}:{settings.port}"
    log.info(
        "serving %d pipeline(s) from %s on %s (default %s); send a frame with: "
        'curl -F rgb=@examples/scene.jpg -F camera="$(cat examples/camera.json)" %s/v1/pose',
        len(rt.pipelines),
        settings.store,
        url,
        rt.store.default_pipeline,
        url,
    )
    config = uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        log_config=None,
        access_log=False,
        timeout_graceful_shutdown=math.ceil(settings.shutdown_grace_s),
        # the connection guards (header, body and keep-alive timeouts, the connection cap)
        http=guarded_protocol(settings.http, app.state.metrics),
        timeout_keep_alive=math.ceil(settings.http.keep_alive_timeout_s),
        limit_concurrency=None,  # the protocol's cap, which makes room before refusing
    )
    # uvicorn drains on SIGTERM/SIGINT, then re-raises the signal to the handler it found;
    # a no-op handler there makes a drained shutdown exit 0
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: None)
    uvicorn.Server(config).run()
    log.info("stopped")
    return 0


def _models_check(args: argparse.Namespace) -> int:
    from service.runtime import Runtime
    from service.settings import load_settings

    settings = load_settings(store=Path(args.dir))
    settings.batching.warmup = False
    try:
        rt = Runtime(settings)
    except SextantError as exc:
        print(f"{args.dir}: INVALID\n  {exc.detail}", file=sys.stderr)
        return 1
    summary = {
        "store": str(args.dir),
        "default_pipeline": rt.store.default_pipeline,
        "pipelines": {
            name: {
                "kind": p.kind,
                "detector": p.detector.manifest.name,
                "pose_model": p.pose_model.manifest.name,
                "objects": len(p.objects.objects),
            }
            for name, p in sorted(rt.pipelines.items())
        },
        "models": {
            n: {"kind": m.manifest.kind, "version": m.version}
            for n, m in sorted(rt.store.models.items())
        },
    }
    print(json.dumps(summary, indent=2))
    print(f"{args.dir}: OK", file=sys.stderr)
    return 0


def build_parser() -> argparse.ArgumentParser:
    # imported here, not at the top: they load numpy, which must come after main() has set
    # OPENBLAS_NUM_THREADS (a failing import fails the command, as it should)
    from service.bench.cli import add_bench_parser
    from service.eval.cli import add_eval_parser

    parser = argparse.ArgumentParser(
        prog="sextant", description="6D object pose estimation service"
    )
    sub = parser.add_subparsers(dest="command", required=True)

    serve = sub.add_parser("serve", help="serve a model store over HTTP")
    serve.add_argument("--host", default=None, help="bind address (default 127.0.0.1)")
    serve.add_argument("--port", type=int, default=None, help="port (default 8080)")
    serve.add_argument("--store", type=Path, default=None, help="model store folder")
    serve.add_argument("--config", type=Path, default=None, help="TOML or JSON settings file")
    serve.set_defaults(func=_serve)

    models = sub.add_parser("models", help="model store tools")
    models_sub = models.add_subparsers(dest="models_command", required=True)
    check = models_sub.add_parser("check", help="validate a store without serving it")
    check.add_argument("dir", type=Path)
    check.set_defaults(func=_models_check)

    add_eval_parser(sub)
    add_bench_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    # small matrix products in the solvers run beside onnxruntime's threads; a second BLAS
    # thread per call only fights them for the cores (set before numpy loads)
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())

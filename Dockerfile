# syntax=docker/dockerfile:1
# Sextant: the pose service with the bundled model store, as a non-root, runtime-only image.
#
#   docker build -t sextant:0.1.0 .
#   docker run --rm -p 8080:8080 --cpus 2 --memory 2g sextant:0.1.0
#   docker run --rm -p 8080:8080 -v "$PWD/my_store:/app/model_store:ro" sextant:0.1.0
#
# Configuration is environment only (SEXTANT_*; nested sections with "__", e.g.
# SEXTANT_LIMITS__MAX_PIXELS); see docs/deployment.md. onnxruntime's thread count follows the
# container's CPU quota (--cpus / resources.limits.cpu): the service reads the cgroup itself.

ARG PYTHON_IMAGE=python:3.11-slim
# The runtime stage's base: the same image as a rule. Without a registry, deploy/image/base.sh
# builds both from Debian packages, the runtime one without pip, venv, docs and apt's lists.
ARG RUNTIME_IMAGE=python:3.11-slim

# --- build: install the package and its runtime dependencies into a venv ---------------
FROM ${PYTHON_IMAGE} AS build
ENV PIP_DISABLE_PIP_VERSION_CHECK=1 \
    PIP_NO_CACHE_DIR=1 \
    PYTHONDONTWRITEBYTECODE=1
RUN python -m venv /opt/venv
ENV PATH=/opt/venv/bin:$PATH
WORKDIR /src
# README* may be absent; pyproject.toml always matches, so the COPY never fails.
COPY pyproject.toml README* ./
COPY service ./service
# Runtime dependencies only: no [test] / [train] extras, no torch; then no pip or setuptools and
# none of the dependencies' own test suites. The checks at the end run with -P (no current folder
# on sys.path) so that they import the installed package, not /src: numba keys its cache by the
# source files' folder. Behind a TLS-inspecting proxy, pass its CA bundle as
# the build secret "build-ca" (deploy/image/build.sh does): pip uses it, no layer keeps it.
RUN --mount=type=secret,id=build-ca,target=/run/secrets/build-ca \
    if [ -f /run/secrets/build-ca ]; then export PIP_CERT=/run/secrets/build-ca; fi \
    && pip install --no-cache-dir . \
    && pip uninstall --yes --quiet pip setuptools wheel \
    && find /opt/venv -depth -type d -path "*/site-packages/*" -name tests -exec rm -rf {} + \
    && python -P -c "import service.cli, service.api.app, cv2, onnxruntime, scipy.spatial, uvicorn" \
    && NUMBA_CACHE_DIR=/opt/numba-cache python -P -c \
       "from service.geometry import kernels; kernels.warm_up()"

# --- runtime: the venv, the model store, an unprivileged user -------------------------
FROM ${RUNTIME_IMAGE} AS runtime
LABEL org.opencontainers.image.title="sextant" \
      org.opencontainers.image.description="HTTP service for 6D object pose estimation" \
      org.opencontainers.image.licenses="Apache-2.0"
RUN groupadd --system --gid 10001 sextant \
    && useradd --system --uid 10001 --gid sextant --no-create-home \
       --home-dir /nonexistent --shell /usr/sbin/nologin sextant
COPY --from=build /opt/venv /opt/venv
# The geometry kernels as numba compiled them at build time. numba caches only where it can
# write, and the root file system may be read-only (--read-only --tmpfs /tmp): `sextant serve`
# copies them into NUMBA_CACHE_DIR under /tmp (SEXTANT_KERNEL_CACHE_SEED), so a container
# compiles nothing unless its CPU differs from the build machine's (then once, ~10-20 s).
COPY --from=build /opt/numba-cache /opt/numba-cache
# The bundled store, read-only to the service user. Mount your own over it with
# -v /path/to/store:/app/model_store:ro (no VOLUME here: an anonymous volume would keep
# serving stale models after an image upgrade).
COPY model_store /app/model_store
ENV PATH=/opt/venv/bin:$PATH \
    PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    SEXTANT_HOST=0.0.0.0 \
    SEXTANT_PORT=8080 \
    SEXTANT_STORE=/app/model_store \
    NUMBA_CACHE_DIR=/tmp/numba-cache \
    SEXTANT_KERNEL_CACHE_SEED=/opt/numba-cache
WORKDIR /app
USER 10001:10001
EXPOSE 8080
HEALTHCHECK --interval=15s --timeout=5s --start-period=60s --retries=3 \
    CMD ["python", "-c", "import os, urllib.request; urllib.request.urlopen('http://127.0.0.1:' + os.environ.get('SEXTANT_PORT', '8080') + '/healthz', timeout=4)"]
ENTRYPOINT ["sextant", "serve"]

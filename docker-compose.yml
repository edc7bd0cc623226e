# Single host: one Sextant container with CPU/memory limits, a health check and the model
# store mounted read-only from ./model_store (edit the volume to serve another store).
#
#   docker compose up --build -d
#   curl -s localhost:8080/healthz
#
# Scale on one host with `docker compose up -d --scale sextant=3` only behind a proxy: each
# replica needs its own host port (remove the fixed "8080:8080" mapping first).
name: sextant

services:
  sextant:
    build:
      context: .
      dockerfile: Dockerfile
    image: sextant:0.1.0
    restart: unless-stopped
    init: true
    ports:
      - "8080:8080"
    environment:
      SEXTANT_HOST: 0.0.0.0
      SEXTANT_PORT: "8080"
      SEXTANT_STORE: /app/model_store
      SEXTANT_LOG_LEVEL: info
      # SEXTANT_AUTH__API_KEYS: '["change-me"]'
      # SEXTANT_FETCH__ALLOW_NETWORKS: '["10.20.0.0/16"]'
    volumes:
      - type: bind
        source: ./model_store
        target: /app/model_store
        read_only: true
    read_only: true
    tmpfs:
      - /tmp
    security_opt:
      - no-new-privileges:true
    cap_drop:
      - ALL
    stop_grace_period: 30s
    deploy:
      resources:
        limits:
          # onnxruntime sizes its thread pool from this quota.
          cpus: "2"
          memory: 4G  # the bundled store (11 models): ~2.7 GB resident after the warm-up
        reservations:
          cpus: "1"
          memory: 1G
    healthcheck:
      test:
        - CMD
        - python
        - -c
        - "import urllib.request; urllib.request.urlopen('http://127.0.0.1:8080/healthz', timeout=4)"
      interval: 15s
      timeout: 5s
      retries: 3
      start_period: 60s

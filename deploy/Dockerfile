# syntax=docker/dockerfile:1
# skycast service image.  Build from the repository root:
#   docker build -f deploy/Dockerfile -t skycast .
# Stage 1 builds the wheel; stage 2 installs only the wheel (no compilers, no sources).

# Every package, build backend included, comes from deploy/runtime.lock: the versions (and
# hashes) of requirements.lock that the runtime needs, which `make test` ran with.
FROM python:3.11-slim AS build
WORKDIR /src
COPY deploy/runtime.lock /tmp/runtime.lock
RUN pip install --no-cache-dir --require-hashes --no-deps -r /tmp/runtime.lock
COPY pyproject.toml README.md ./
COPY planner ./planner
COPY service ./service
COPY mavlink_bridge ./mavlink_bridge
RUN pip wheel --no-cache-dir --no-deps --no-build-isolation --wheel-dir /dist .

FROM python:3.11-slim AS runtime
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    SKYCAST_HOST=0.0.0.0 \
    SKYCAST_PORT=8000 \
    SKYCAST_DATABASE_URL=sqlite:////var/lib/skycast/skycast.db
RUN useradd --system --uid 10001 --home-dir /var/lib/skycast --shell /usr/sbin/nologin skycast \
    && mkdir -p /var/lib/skycast && chown skycast:skycast /var/lib/skycast
COPY --from=build /dist/*.whl /tmp/wheels/
COPY deploy/runtime.lock /tmp/runtime.lock
# The lock (with psycopg, so that SKYCAST_DATABASE_URL=postgresql+psycopg://... works in the
# same image), then skycast itself without dependencies.
RUN pip install --no-cache-dir --require-hashes --no-deps -r /tmp/runtime.lock \
    && pip install --no-cache-dir --no-deps /tmp/wheels/*.whl && rm -rf /tmp/wheels /tmp/runtime.lock
# The planner's compiled kernels (numba), built once into the image; the service user may
# add to the cache (a kernel meeting new argument types compiles and is kept).
ENV NUMBA_CACHE_DIR=/var/cache/skycast/numba
RUN mkdir -p "$NUMBA_CACHE_DIR" && python -c "import planner; planner.warm_up()" \
    && chown -R skycast:skycast /var/cache/skycast
USER skycast
WORKDIR /var/lib/skycast
VOLUME ["/var/lib/skycast"]
EXPOSE 8000
HEALTHCHECK --interval=10s --timeout=3s --start-period=40s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/readyz', timeout=2).status == 200 else 1)"]
# The same entry point as `make run`, the systemd unit and the restart tests.
CMD ["skycast", "serve"]

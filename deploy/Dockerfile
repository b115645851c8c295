# syntax=docker/dockerfile:1
# skycast service image.  Build from the repository root:
#   docker build -f deploy/Dockerfile -t skycast .
# Stage 1 builds the wheel; stage 2 installs only the wheel (no compilers, no sources).

FROM python:3.11-slim AS build
WORKDIR /src
RUN pip install --no-cache-dir build
COPY pyproject.toml README.md ./
COPY planner ./planner
COPY service ./service
COPY mavlink_bridge ./mavlink_bridge
RUN python -m build --wheel --outdir /dist

FROM python:3.11-slim AS runtime
ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    SKYCAST_HOST=0.0.0.0 \
    SKYCAST_PORT=8000 \
    SKYCAST_DATABASE_URL=sqlite:////var/lib/skycast/skycast.db
RUN useradd --system --uid 10001 --home-dir /var/lib/skycast --shell /usr/sbin/nologin skycast \
    && mkdir -p /var/lib/skycast && chown skycast:skycast /var/lib/skycast
COPY --from=build /dist/*.whl /tmp/wheels/
# psycopg: so that SKYCAST_DATABASE_URL=postgresql+psycopg://... works in the same image.
RUN pip install --no-cache-dir /tmp/wheels/*.whl "psycopg[binary]>=3.1" && rm -rf /tmp/wheels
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

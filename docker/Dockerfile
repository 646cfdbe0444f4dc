# omniplan service image: slim Python, the package installed from source, a non-root user.
# Build from the repository root:  docker build -f docker/Dockerfile -t omniplan .
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    OMNIPLAN_DATA_DIR=/data \
    NUMBA_CACHE_DIR=/tmp/numba-cache \
    MPLCONFIGDIR=/tmp/matplotlib

WORKDIR /app

# Dependencies first (from the project metadata), so code edits do not re-download wheels.
COPY pyproject.toml README.md ./
COPY dynamics ./dynamics
COPY planner ./planner
COPY api ./api
# The dask extra lets the same image run the scheduler and the workers; psycopg is the driver
# for the optional PostgreSQL profile (OMNIPLAN_DATABASE_URL=postgresql+psycopg://...).
RUN pip install ".[dask]" "psycopg[binary]>=3.1"

RUN groupadd --system --gid 10001 omniplan \
    && useradd --system --uid 10001 --gid omniplan --home-dir /app --shell /usr/sbin/nologin omniplan \
    && mkdir -p /data \
    && chown omniplan:omniplan /data

USER 10001:10001
VOLUME ["/data"]
EXPOSE 8000

HEALTHCHECK --interval=15s --timeout=3s --start-period=30s --retries=3 \
    CMD ["python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/livez', timeout=2).status == 200 else 1)"]

CMD ["omniplan", "serve", "--host", "0.0.0.0", "--port", "8000", "--data-dir", "/data"]

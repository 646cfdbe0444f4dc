# omniplan service image: slim Python, the package installed from source, a non-root user.
# Build from the repository root:  docker build -f docker/Dockerfile -t omniplan .
# (.dockerignore at the root keeps the context to the files below.)
FROM python:3.11-slim

ENV PYTHONDONTWRITEBYTECODE=1 \
    PYTHONUNBUFFERED=1 \
    PIP_NO_CACHE_DIR=1 \
    PIP_DISABLE_PIP_VERSION_CHECK=1 \
    OMNIPLAN_DATA_DIR=/data \
    NUMBA_CACHE_DIR=/opt/numba-cache \
    MPLCONFIGDIR=/tmp/matplotlib

WORKDIR /app

# Dependencies first, from the project metadata alone and pinned by the lock file, so an edit of
# the source reuses this layer instead of re-downloading every wheel. The dask extra lets the same
# image run the scheduler and the workers; psycopg is the driver for the optional PostgreSQL
# profile (OMNIPLAN_DATABASE_URL=postgresql+psycopg://...).
COPY pyproject.toml README.md requirements.lock ./
RUN python -c "import tomllib; p = tomllib.load(open('pyproject.toml', 'rb'))['project']; print('\n'.join(p['dependencies'] + p['optional-dependencies']['dask']))" > /tmp/requirements.txt \
    && pip install -c requirements.lock -r /tmp/requirements.txt "psycopg[binary]>=3.1" \
    && rm /tmp/requirements.txt

# Then the source, installed without touching the dependencies.
COPY dynamics ./dynamics
COPY planner ./planner
COPY api ./api
RUN pip install --no-deps .

# Compile the numba kernels into the image's cache at build, so the first plan of a container
# does not pay for it; the cache is readable (and extendable) by the service user.
RUN omniplan warmup \
    && chmod -R a+rwX /opt/numba-cache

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

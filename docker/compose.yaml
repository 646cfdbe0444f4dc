# omniplan: the API, a Dask scheduler and two workers (batch map evaluation), optional PostgreSQL.
#   docker compose -f docker/compose.yaml up --build
#   OMNIPLAN_DATABASE_URL=postgresql+psycopg://omniplan:omniplan@postgres:5432/omniplan \
#     docker compose -f docker/compose.yaml --profile postgres up --build
name: omniplan

# Every omniplan service builds (or reuses) the same image, so none of them tries to pull it.
x-omniplan-image: &omniplan-image
  image: omniplan:latest
  build:
    context: ..
    dockerfile: docker/Dockerfile
  user: "10001:10001"
  restart: unless-stopped

x-dask-worker: &dask-worker
  <<: *omniplan-image
  command: ["dask", "worker", "tcp://scheduler:8786", "--nworkers", "1", "--nthreads", "1", "--memory-limit", "2GiB"]
  depends_on:
    scheduler:
      condition: service_healthy
  environment:
    NUMBA_CACHE_DIR: /tmp/numba-cache

services:
  api:
    <<: *omniplan-image
    ports:
      - "8000:8000"
    environment:
      OMNIPLAN_DATA_DIR: /data
      OMNIPLAN_DASK_ADDRESS: tcp://scheduler:8786
      OMNIPLAN_LOAD_EXAMPLE: "true"
      # Empty means SQLite in /data; set it (with the postgres profile) for PostgreSQL.
      OMNIPLAN_DATABASE_URL: ${OMNIPLAN_DATABASE_URL:-}
    volumes:
      - omniplan-data:/data
    depends_on:
      scheduler:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "python", "-c", "import sys, urllib.request; sys.exit(0 if urllib.request.urlopen('http://127.0.0.1:8000/livez', timeout=2).status == 200 else 1)"]
      interval: 15s
      timeout: 3s
      start_period: 30s
      retries: 3

  scheduler:
    <<: *omniplan-image
    # The dashboard (:8787) is not published: it has no authentication (docs/operations.md).
    # To look at it from this host only:
    #   docker compose -f docker/compose.yaml -f docker/compose.dashboard.yaml up
    command: ["dask", "scheduler", "--host", "0.0.0.0", "--port", "8786", "--dashboard-address", ":8787"]
    healthcheck:
      test: ["CMD", "python", "-c", "import socket; socket.create_connection(('127.0.0.1', 8786), 2).close()"]
      interval: 10s
      timeout: 3s
      start_period: 10s
      retries: 5

  worker-1:
    <<: *dask-worker

  worker-2:
    <<: *dask-worker

  postgres:
    image: postgres:16-alpine
    profiles: ["postgres"]
    environment:
      POSTGRES_DB: omniplan
      POSTGRES_USER: omniplan
      POSTGRES_PASSWORD: ${OMNIPLAN_POSTGRES_PASSWORD:-omniplan}
    volumes:
      - postgres-data:/var/lib/postgresql/data
    healthcheck:
      test: ["CMD-SHELL", "pg_isready -U omniplan -d omniplan"]
      interval: 10s
      timeout: 3s
      retries: 5
    restart: unless-stopped

volumes:
  omniplan-data:
  postgres-data:

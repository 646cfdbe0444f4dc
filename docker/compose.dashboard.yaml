# Opt-in override: publish the Dask dashboard on the host's loopback interface only.
#   docker compose -f docker/compose.yaml -f docker/compose.dashboard.yaml up
services:
  scheduler:
    ports:
      - "127.0.0.1:8787:8787"

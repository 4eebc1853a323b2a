# biped-a3c as a cluster: one param-server and N workers.
#
#   deploy/build-image                                   # the image, FROM scratch
#   docker compose -f deploy/docker-compose.yml up -d --scale worker=3   (or docker-compose)
#   target/release/biped watch --connect tcp/127.0.0.1:7447 --run cluster
#   docker compose -f deploy/docker-compose.yml down -v  # -v also removes the run volume
#
# BIPED_IMAGE, BIPED_CONFIG (a file in configs/), BIPED_PORT (the host port
# of the zenoh endpoint) and BIPED_BIND (the host address it is published on,
# 127.0.0.1 unless set) can be set in the environment. The param-server runs
# with --insecure: no authentication inside the compose network yet (see
# deploy/zenoh/README.md for mTLS and passwords).
x-image: &image ${BIPED_IMAGE:-biped-a3c:latest}

services:
  param-server:
    image: *image
    command: ["param-server", "--config", "/configs/${BIPED_CONFIG:-cluster.toml}",
              "--listen", "tcp/0.0.0.0:7447", "--run-dir", "/runs/cluster", "--insecure"]
    volumes:
      - runs:/runs                  # run directory: metrics, checkpoints, model
      - ../configs:/configs:ro
    ports:
      - "${BIPED_BIND:-127.0.0.1}:${BIPED_PORT:-7447}:7447"  # for `biped watch` on the host; loopback unless BIPED_BIND says otherwise
    stop_signal: SIGTERM            # the server writes a checkpoint, then exits
    stop_grace_period: 20s
    healthcheck:
      test: ["CMD", "/biped", "health", "--connect", "tcp/127.0.0.1:7447", "--run", "cluster", "--role", "server", "--timeout", "4"]
      interval: 5s
      timeout: 6s
      retries: 6
      start_period: 5s
    restart: unless-stopped

  worker:
    image: *image
    command: ["worker", "--config", "/configs/${BIPED_CONFIG:-cluster.toml}",
              "--connect", "tcp/param-server:7447"]
    volumes:
      - ../configs:/configs:ro
    depends_on:
      param-server:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "/biped", "health", "--connect", "tcp/param-server:7447", "--run", "cluster", "--role", "worker", "--timeout", "4"]
      interval: 5s
      timeout: 6s
      retries: 6
      start_period: 5s
    restart: on-failure

volumes:
  runs:

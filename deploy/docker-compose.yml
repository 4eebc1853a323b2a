# biped-a3c as a cluster on one host: one param-server and N workers, closed
# by default: a password per role and access control by role, default deny
# (deploy/zenoh/server.json5), over TCP (zenoh 1.10's encrypted links fail a
# cluster: see deploy/zenoh/README.md). The workers join the server's IPC
# namespace, so the weights and gradients pass through shared memory in
# pools sized to the containers' memlock limit; only small descriptors cross
# TCP. For workers that must not share memory with the server, add the
# tcp/ file: -f deploy/docker-compose.yml -f deploy/docker-compose.tcp.yml
# (docs/cluster.md, "Shared memory or TCP").
#
#   deploy/zenoh/make-certs                              # once, from the repository: the secrets (git-ignored)
#   deploy/build-image                                   # the image, FROM scratch
#   docker compose -f deploy/docker-compose.yml up -d --scale worker=3   (or docker-compose)
#   target/release/biped watch --connect tcp/127.0.0.1:7447 --run cluster \
#       --zenoh-config deploy/zenoh/certs/watcher.json5
#   docker compose -f deploy/docker-compose.yml down -v  # -v also removes the run volume
#
# BIPED_IMAGE, BIPED_CONFIG (a file in configs/), BIPED_PORT (the host port
# of the zenoh endpoint), BIPED_BIND (the host address it is published on,
# 127.0.0.1 unless set) and BIPED_SECRETS (the secrets' folder, default
# deploy/zenoh/certs) can be set in the environment. Each container mounts
# only its own secrets, read-only; the CA's private key is never mounted.
x-image: &image ${BIPED_IMAGE:-biped-a3c:latest}
x-hardening: &hardening
  read_only: true
  tmpfs: [/tmp]
  cap_drop: [ALL]
  security_opt: ["no-new-privileges:true"]
  mem_limit: 1g
  pids_limit: 256
  working_dir: /          # the zenoh configs name deploy/zenoh/... from here
  logging:
    driver: json-file
    options: { max-size: "10m", max-file: "3" }

services:
  param-server:
    image: *image
    <<: *hardening
    command: ["param-server", "--config", "/configs/${BIPED_CONFIG:-cluster.toml}",
              "--run-dir", "/runs/cluster"]
    volumes:
      - runs:/runs                  # run directory: metrics, checkpoints, model
      - shm:/dev/shm                # shared with the workers: see the top of this file
      - ../configs:/configs:ro
      - ./zenoh/server.json5:/deploy/zenoh/server.json5:ro
      - ${BIPED_SECRETS:-./zenoh/certs}/ca.pem:/deploy/zenoh/certs/ca.pem:ro
      - ${BIPED_SECRETS:-./zenoh/certs}/server.pem:/deploy/zenoh/certs/server.pem:ro
      - ${BIPED_SECRETS:-./zenoh/certs}/server.key:/deploy/zenoh/certs/server.key:ro
      - ${BIPED_SECRETS:-./zenoh/certs}/users.txt:/deploy/zenoh/certs/users.txt:ro
      # the health check's credential: the watcher's (it sees liveliness)
      - ${BIPED_SECRETS:-./zenoh/certs}/watcher.pem:/deploy/zenoh/certs/watcher.pem:ro
      - ${BIPED_SECRETS:-./zenoh/certs}/watcher.key:/deploy/zenoh/certs/watcher.key:ro
      - ${BIPED_SECRETS:-./zenoh/certs}/watcher.json5:/deploy/zenoh/certs/watcher.json5:ro
    ports:
      # loopback unless BIPED_BIND says otherwise
      - "${BIPED_BIND:-127.0.0.1}:${BIPED_PORT:-7447}:7447"
    stop_signal: SIGTERM            # the server writes a checkpoint, then exits
    stop_grace_period: 20s
    healthcheck:
      test: ["CMD", "/biped", "health", "--connect", "tcp/127.0.0.1:7447", "--run", "cluster", "--role", "server",
             "--timeout", "4", "--zenoh-config", "deploy/zenoh/certs/watcher.json5"]
      interval: 5s
      timeout: 6s
      retries: 6
      start_period: 5s
    restart: unless-stopped

  worker:
    image: *image
    <<: *hardening
    command: ["worker", "--config", "/configs/${BIPED_CONFIG:-cluster.toml}",
              "--zenoh-config", "deploy/zenoh/certs/worker.json5"]
    volumes:
      - shm:/dev/shm                # the server's: see the top of this file
      - ../configs:/configs:ro
      - ${BIPED_SECRETS:-./zenoh/certs}/ca.pem:/deploy/zenoh/certs/ca.pem:ro
      - ${BIPED_SECRETS:-./zenoh/certs}/worker.pem:/deploy/zenoh/certs/worker.pem:ro
      - ${BIPED_SECRETS:-./zenoh/certs}/worker.key:/deploy/zenoh/certs/worker.key:ro
      - ${BIPED_SECRETS:-./zenoh/certs}/worker.json5:/deploy/zenoh/certs/worker.json5:ro
    depends_on:
      param-server:
        condition: service_healthy
    healthcheck:
      test: ["CMD", "/biped", "health", "--connect", "tcp/param-server:7447", "--run", "cluster", "--role", "worker",
             "--timeout", "4", "--zenoh-config", "deploy/zenoh/certs/worker.json5"]
      interval: 5s
      timeout: 6s
      retries: 6
      start_period: 5s
    restart: on-failure

volumes:
  runs:
  # /dev/shm of the server and the workers: one tmpfs, bounded, owned by the
  # containers' user; it outlives a restart of any one container, so a
  # restarted server shares memory with the workers again
  shm:
    driver_opts: { type: tmpfs, device: tmpfs, o: "size=256m,uid=10001,gid=10001,mode=0700" }

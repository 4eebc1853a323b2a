# The strict variant of deploy/docker-compose.yml: no memory shared between
# the containers. Each gets a /dev/shm of its own in place of the shared
# one, and nothing goes through zenoh's shared memory (--no-shared-memory):
# the weights and gradients cross TCP, in bf16. For workers that must not
# be able to write what the server or the other workers read
# (docs/security.md, "Shared memory").
#
#   docker compose -f deploy/docker-compose.yml -f deploy/docker-compose.tcp.yml up -d --scale worker=3
x-private-shm: &private-shm
  type: tmpfs
  target: /dev/shm
  tmpfs: { size: 16777216 }

services:
  param-server:
    command: ["param-server", "--config", "/configs/${BIPED_CONFIG:-cluster.toml}",
              "--run-dir", "/runs/cluster", "--no-shared-memory"]
    volumes:
      - *private-shm
  worker:
    command: ["worker", "--config", "/configs/${BIPED_CONFIG:-cluster.toml}",
              "--zenoh-config", "deploy/zenoh/certs/worker.json5", "--no-shared-memory"]
    volumes:
      - *private-shm

# Three hosts on one machine: host A runs the param-server; hosts B and C
# each run a zenoh router (`biped router`) and 2 workers on a network of
# their own. Only the routers and the server share the "wan" network, so
# every worker reaches the server through its own host's router. The
# routers reach the server over quic/ (TLS 1.3, both sides' certificates
# checked, the router logged in as the `router` role); each host's workers
# reach their router over tcp/ with their own role's password, on a network
# no other host sees. deploy/hosts/test runs it under faults.
#
#   deploy/zenoh/make-certs && deploy/build-image
#   docker compose -f deploy/hosts/docker-compose.yml up -d --scale worker-b=2 --scale worker-c=2
#
# BIPED_IMAGE, BIPED_SECRETS (default deploy/zenoh/certs) and BIPED_RUNS
# (the run directory's host folder, writable by uid 10001) can be set.
x-image: &image ${BIPED_IMAGE:-biped-a3c:latest}
x-hardening: &hardening
  read_only: true
  tmpfs: [/tmp]
  cap_drop: [ALL]
  security_opt: ["no-new-privileges:true"]
  mem_limit: 1g
  pids_limit: 256
  working_dir: /
  logging:
    driver: json-file
    options: { max-size: "10m", max-file: "3" }
x-router: &router
  image: *image
  <<: *hardening
  command: ["router", "--listen", "tcp/0.0.0.0:7448", "--connect", "quic/param-server:7447",
            "--zenoh-config", "deploy/zenoh/router.json5", "--login-file", "deploy/zenoh/certs/router.user",
            "--no-shared-memory"]
  volumes:
    - ../zenoh/router.json5:/deploy/zenoh/router.json5:ro
    - ${BIPED_SECRETS:-../zenoh/certs}/ca.pem:/deploy/zenoh/certs/ca.pem:ro
    - ${BIPED_SECRETS:-../zenoh/certs}/router.pem:/deploy/zenoh/certs/router.pem:ro
    - ${BIPED_SECRETS:-../zenoh/certs}/router.key:/deploy/zenoh/certs/router.key:ro
    - ${BIPED_SECRETS:-../zenoh/certs}/router.user:/deploy/zenoh/certs/router.user:ro
    - ${BIPED_SECRETS:-../zenoh/certs}/clients.txt:/deploy/zenoh/certs/clients.txt:ro
  stop_signal: SIGTERM
  restart: unless-stopped
x-worker: &worker
  image: *image
  <<: *hardening
  # the router of the worker's own host: `router` on its network
  command: ["worker", "--config", "/configs/cluster.toml", "--connect", "tcp/router:7448",
            "--zenoh-config", "deploy/zenoh/certs/worker.json5", "--no-shared-memory"]
  volumes:
    - ../../configs:/configs:ro
    - ${BIPED_SECRETS:-../zenoh/certs}/ca.pem:/deploy/zenoh/certs/ca.pem:ro
    - ${BIPED_SECRETS:-../zenoh/certs}/worker.pem:/deploy/zenoh/certs/worker.pem:ro
    - ${BIPED_SECRETS:-../zenoh/certs}/worker.key:/deploy/zenoh/certs/worker.key:ro
    - ${BIPED_SECRETS:-../zenoh/certs}/worker.json5:/deploy/zenoh/certs/worker.json5:ro
  restart: on-failure

services:
  param-server:
    image: *image
    <<: *hardening
    command: ["param-server", "--config", "/configs/cluster.toml", "--run-dir", "/runs/hosts",
              "--listen", "quic/0.0.0.0:7447", "--no-shared-memory"]
    networks: [wan]
    volumes:
      - ${BIPED_RUNS:-runs}:/runs
      - ../../configs:/configs:ro
      - ../zenoh/server.json5:/deploy/zenoh/server.json5:ro
      - ${BIPED_SECRETS:-../zenoh/certs}/ca.pem:/deploy/zenoh/certs/ca.pem:ro
      - ${BIPED_SECRETS:-../zenoh/certs}/server.pem:/deploy/zenoh/certs/server.pem:ro
      - ${BIPED_SECRETS:-../zenoh/certs}/server.key:/deploy/zenoh/certs/server.key:ro
      - ${BIPED_SECRETS:-../zenoh/certs}/users.txt:/deploy/zenoh/certs/users.txt:ro
    stop_signal: SIGTERM
    stop_grace_period: 20s
    restart: unless-stopped

  router-b:
    <<: *router
    networks:
      wan: {}
      lan-b: { aliases: [router] }
  router-c:
    <<: *router
    networks:
      wan: {}
      lan-c: { aliases: [router] }

  worker-b:
    <<: *worker
    networks: [lan-b]
  worker-c:
    <<: *worker
    networks: [lan-c]

networks:
  wan: {}
  lan-b: { internal: true }
  lan-c: { internal: true }

volumes:
  runs:

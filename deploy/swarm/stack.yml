# biped-a3c as a Docker Swarm stack, for several nodes: the param-server (1
# replica, on the node labelled biped-runs=true, which holds its run
# volume), a zenoh router on every node (mode: global) and N workers, on an
# encrypted overlay network. The credentials are swarm secrets (created
# with `docker secret create`, never read from the host at run time); the
# zenoh configs and the run config are swarm configs. README, "Across
# hosts", has the steps; deploy/swarm/test runs it on a one-node swarm.
#
#   docker stack deploy --resolve-image never -c deploy/swarm/stack.yml biped
#
# BIPED_IMAGE (default biped-a3c:latest) and BIPED_WORKERS (default 2) can
# be set. No port is published: watch from a container on the overlay, or
# publish a router's port where you choose (README).
version: "3.9"

x-hardening: &hardening
  image: ${BIPED_IMAGE:-biped-a3c:latest}
  user: "10001:10001"
  read_only: true
  cap_drop: [ALL]
  working_dir: /            # the zenoh configs name deploy/zenoh/... from here
  stop_signal: SIGTERM
  logging:
    driver: json-file
    options: { max-size: "10m", max-file: "3" }

x-secret: &secret { uid: "10001", gid: "10001", mode: 0400 }

services:
  param-server:
    <<: *hardening
    command: ["param-server", "--config", "/configs/cluster.toml", "--run-dir", "/runs/cluster",
              "--listen", "quic/0.0.0.0:7447", "--no-shared-memory"]
    stop_grace_period: 20s
    networks: [wan]
    volumes:
      - runs:/runs
    configs:
      - { source: cluster-toml, target: /configs/cluster.toml, uid: "10001", gid: "10001", mode: 0444 }
      - { source: server-json5, target: /deploy/zenoh/server.json5, uid: "10001", gid: "10001", mode: 0444 }
    secrets:
      - { source: ca-pem, target: /deploy/zenoh/certs/ca.pem, <<: *secret }
      - { source: server-pem, target: /deploy/zenoh/certs/server.pem, <<: *secret }
      - { source: server-key, target: /deploy/zenoh/certs/server.key, <<: *secret }
      - { source: users-txt, target: /deploy/zenoh/certs/users.txt, <<: *secret }
    deploy:
      replicas: 1
      endpoint_mode: dnsrr            # no virtual IP (IPVS may be missing on a node)
      placement:
        constraints: [node.labels.biped-runs == true]
      restart_policy: { condition: any, delay: 2s }
      resources:
        limits: { cpus: "2", memory: 1G, pids: 256 }

  router:
    <<: *hardening
    command: ["router", "--listen", "tcp/0.0.0.0:7448", "--connect", "quic/param-server:7447",
              "--zenoh-config", "deploy/zenoh/router.json5", "--login-file", "deploy/zenoh/certs/router.user",
              "--no-shared-memory"]
    networks: [wan]
    configs:
      - { source: router-json5, target: /deploy/zenoh/router.json5, uid: "10001", gid: "10001", mode: 0444 }
    secrets:
      - { source: ca-pem, target: /deploy/zenoh/certs/ca.pem, <<: *secret }
      - { source: router-pem, target: /deploy/zenoh/certs/router.pem, <<: *secret }
      - { source: router-key, target: /deploy/zenoh/certs/router.key, <<: *secret }
      - { source: router-user, target: /deploy/zenoh/certs/router.user, <<: *secret }
      - { source: clients-txt, target: /deploy/zenoh/certs/clients.txt, <<: *secret }
    deploy:
      mode: global                    # one per node
      endpoint_mode: dnsrr
      restart_policy: { condition: any, delay: 2s }
      resources:
        limits: { cpus: "1", memory: 512M, pids: 256 }

  worker:
    <<: *hardening
    # `router` resolves to every node's router (dnsrr): swarm has no
    # node-local routing, so a worker may reach another node's router; the
    # worker retries until one answers (no depends_on: swarm ignores it)
    command: ["worker", "--config", "/configs/cluster.toml", "--connect", "tcp/router:7448",
              "--zenoh-config", "deploy/zenoh/certs/worker.json5", "--no-shared-memory"]
    networks: [wan]
    configs:
      - { source: cluster-toml, target: /configs/cluster.toml, uid: "10001", gid: "10001", mode: 0444 }
    secrets:
      - { source: ca-pem, target: /deploy/zenoh/certs/ca.pem, <<: *secret }
      - { source: worker-pem, target: /deploy/zenoh/certs/worker.pem, <<: *secret }
      - { source: worker-key, target: /deploy/zenoh/certs/worker.key, <<: *secret }
      - { source: worker-json5, target: /deploy/zenoh/certs/worker.json5, <<: *secret }
    deploy:
      replicas: ${BIPED_WORKERS:-2}
      endpoint_mode: dnsrr
      restart_policy: { condition: any, delay: 2s }
      resources:
        limits: { cpus: "1", memory: 1G, pids: 256 }

networks:
  wan:
    driver: overlay
    attachable: true                  # a watcher container may join it
    driver_opts: { encrypted: "true" }  # IPsec between nodes

volumes:
  runs: {}

configs:
  cluster-toml: { file: ../../configs/cluster.toml }
  server-json5: { file: ../zenoh/server.json5 }
  router-json5: { file: ../zenoh/router.json5 }

# created beforehand from make-certs' output (deploy/swarm/test shows how)
secrets:
  ca-pem: { external: true, name: biped-ca-pem }
  server-pem: { external: true, name: biped-server-pem }
  server-key: { external: true, name: biped-server-key }
  users-txt: { external: true, name: biped-users-txt }
  router-pem: { external: true, name: biped-router-pem }
  router-key: { external: true, name: biped-router-key }
  router-user: { external: true, name: biped-router-user }
  clients-txt: { external: true, name: biped-clients-txt }
  worker-pem: { external: true, name: biped-worker-pem }
  worker-key: { external: true, name: biped-worker-key }
  worker-json5: { external: true, name: biped-worker-json5 }

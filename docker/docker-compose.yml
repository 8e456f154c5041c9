# aemc on one host: broker + server + plant; the "e2e" profile runs the end-to-end check.
#   docker compose -f docker/docker-compose.yml up broker server plant   # run the loop
#   docker compose -f docker/docker-compose.yml up --abort-on-container-exit e2e
#     (add --exit-code-from e2e to get the check's verdict as the exit code)
# Configs are mounted from config/, the same files the native test uses.
name: aemc

x-aemc-build: &aemc-build
  context: ..
  dockerfile: docker/Dockerfile

services:
  broker:
    image: eclipse-mosquitto:2
    volumes:
      - ../config/mosquitto-docker.conf:/mosquitto/config/mosquitto.conf:ro
    healthcheck:
      test: ["CMD", "mosquitto_sub", "-h", "localhost", "-p", "1883", "-t", "$$SYS/broker/uptime", "-C", "1", "-W", "3"]
      interval: 2s
      timeout: 5s
      retries: 15

  server:
    build:
      <<: *aemc-build
      target: server
    command: ["--config", "/etc/aemc/server.json", "--broker", "tcp://broker:1883"]
    volumes:
      - ../config:/etc/aemc:ro
    depends_on:
      broker:
        condition: service_healthy
    restart: unless-stopped

  plant:
    build:
      <<: *aemc-build
      target: plant
    command: ["--config", "/etc/aemc/plant-cil.json", "--broker", "tcp://broker:1883", "--no-status"]
    volumes:
      - ../config:/etc/aemc:ro
    depends_on:
      broker:
        condition: service_healthy
      server:
        condition: service_started

  # The e2e scenario of tests/e2e/e2e.py: Table II + 10 ms jitter + 20 % bursty loss, 32 s.
  plant-e2e:
    build:
      <<: *aemc-build
      target: plant
    command: ["--config", "/etc/aemc/plant-cil.json", "--broker", "tcp://broker:1883", "--no-status",
              "--duration", "32", "--jitter", "0.01", "--burst-loss", "0.2",
              "--summary-json", "/results/plant.json"]
    volumes:
      - ../config:/etc/aemc:ro
      - results:/results
    depends_on:
      broker:
        condition: service_healthy
      server:
        condition: service_started
    profiles: ["e2e"]

  e2e:
    build:
      <<: *aemc-build
      target: e2e
    command: ["--case", "steady", "--external", "broker:1883", "--plant-summary", "/results/plant.json",
              "--bin-dir", "/usr/local/bin", "--config-dir", "/etc/aemc", "--out", "/tmp/e2e"]
    volumes:
      - ../config:/etc/aemc:ro
      - results:/results
    depends_on:
      broker:
        condition: service_healthy
      server:
        condition: service_started
      plant-e2e:
        condition: service_started
    profiles: ["e2e"]

  # The "cluster" profile: etcd and two aemc-server replicas sharing the plant through shard
  # ownership (docs/cluster.md, docs/deployment.md), with checkpoints for a warm hand-over.
  #   docker compose -f docker/docker-compose.yml --profile cluster up broker etcd server-a server-b plant
  # (without the single "server" service: the two replicas serve the plant). Stop one of them
  # and the other takes the plant over within the lease (2 s) and a poll.
  etcd:
    build:
      <<: *aemc-build
      target: etcd
    healthcheck:
      test: ["CMD", "etcdctl", "--endpoints=http://localhost:2379", "endpoint", "health"]
      interval: 2s
      timeout: 5s
      retries: 15
    profiles: ["cluster"]

  server-a:
    build:
      <<: *aemc-build
      target: server
    command: ["--config", "/etc/aemc/server-cluster.json", "--broker", "tcp://broker:1883",
              "--instance-id", "server-a", "--client-id", "aemc-server-a"]
    volumes:
      - ../config:/etc/aemc:ro
    depends_on:
      broker:
        condition: service_healthy
      etcd:
        condition: service_healthy
    restart: unless-stopped
    profiles: ["cluster"]

  server-b:
    build:
      <<: *aemc-build
      target: server
    command: ["--config", "/etc/aemc/server-cluster.json", "--broker", "tcp://broker:1883",
              "--instance-id", "server-b", "--client-id", "aemc-server-b"]
    volumes:
      - ../config:/etc/aemc:ro
    depends_on:
      broker:
        condition: service_healthy
      etcd:
        condition: service_healthy
    restart: unless-stopped
    profiles: ["cluster"]

volumes:
  results:

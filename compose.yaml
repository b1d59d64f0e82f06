# Slave, netem and master in three containers: the demo's defaults (paper
# scenario, 3 s one way through netem, the master runs 60 s, camera frames at
# 10 per second and the operator held until the camera has set the model up).
#
#   make image                      # or: docker compose build (needs python:3.11-slim or a package index)
#   docker compose up --abort-on-container-exit      # Debian's compose 1.29: docker-compose up ...
#   .venv/bin/teleop demo --report-only --out runs/compose    # metrics.json, plots, index.html
#
# Settings from the environment (or an .env file beside this one), defaults in brackets:
# TELEOP_DELAY one-way delay, s [3]; TELEOP_DURATION master's run, s [60]; TELEOP_FRAMES camera frames per s
# [10; 0: none]; TELEOP_VISION_WAIT hold the operator until the camera has set up the model, at most s [16;
# 0: no hold]; TELEOP_SCENARIO [paper]; TELEOP_ROBOT [r1]; TELEOP_OUT host folder for the recording
# [./runs/compose]; TELEOP_IMAGE [teleop-vpm:latest].
#
# Zenoh: peer mode, multicast scouting off, explicit endpoints only, so the
# master reaches the slave only through netem although all three share one
# network: slave listens on slave:7447, netem connects there (slave side) and
# listens on netem:7448 (master side), the master connects to netem:7448.
# Each starts once the one before it listens (healthcheck: its port in
# /proc/net/tcp, no connection made), as teleop demo does. Every node
# records to $TELEOP_OUT/recording (MCAP per node, the npz series the report
# uses, stats JSON). With --abort-on-container-exit the others stop when the
# master ends; Ctrl-C or `docker compose down` stops all: the nodes get
# SIGINT and stop cleanly.
# Written for the Compose Specification (compose v2) and Debian's docker-compose
# 1.29 (hence no top-level name: the project is named after the folder, or -p
# NAME); tests/nodes/test_compose.py checks both files with each and runs this
# one on compose v2 (2.40.3, the test extra's compose-go), compose.mtls.yaml on 1.29.
# compose.mtls.yaml: the same over mutual TLS with access control.

services:
  slave:
    build:
      context: .
      args:
        BASE: "${TELEOP_BASE:-python:3.11-slim}"
    image: "${TELEOP_IMAGE:-teleop-vpm:latest}"
    init: true
    stop_signal: SIGINT
    volumes:
      - "${TELEOP_OUT:-./runs/compose}:/out"
    command: ["slave", "--robot", "${TELEOP_ROBOT:-r1}", "--scenario", "${TELEOP_SCENARIO:-paper}", "--listen", "tcp/0.0.0.0:7447", "--frames", "${TELEOP_FRAMES:-10}", "--status-every", "1", "--record", "/out/recording"]
    healthcheck:
      test: ["CMD-SHELL", "grep -qE ':1D17 0+:0000 0A' /proc/net/tcp /proc/net/tcp6"]  # listening on 7447
      interval: 1s
      timeout: 2s
      retries: 60

  netem:
    image: "${TELEOP_IMAGE:-teleop-vpm:latest}"
    init: true
    stop_signal: SIGINT
    depends_on:
      slave:
        condition: service_healthy
    volumes:
      - "${TELEOP_OUT:-./runs/compose}:/out"
    command: ["netem", "--robot", "${TELEOP_ROBOT:-r1}", "--slave-connect", "tcp/slave:7447", "--master-listen", "tcp/0.0.0.0:7448", "--delay", "${TELEOP_DELAY:-3}", "--status-every", "1", "--record", "/out/recording"]
    healthcheck:
      test: ["CMD-SHELL", "grep -qE ':1D18 0+:0000 0A' /proc/net/tcp /proc/net/tcp6"]  # listening on 7448
      interval: 1s
      timeout: 2s
      retries: 60

  master:
    image: "${TELEOP_IMAGE:-teleop-vpm:latest}"
    init: true
    stop_signal: SIGINT
    depends_on:
      netem:
        condition: service_healthy
    volumes:
      - "${TELEOP_OUT:-./runs/compose}:/out"
    command: ["master", "--robot", "${TELEOP_ROBOT:-r1}", "--scenario", "${TELEOP_SCENARIO:-paper}", "--connect", "tcp/netem:7448", "--duration", "${TELEOP_DURATION:-60}", "--wait-for-vision", "${TELEOP_VISION_WAIT:-16}", "--status-every", "1", "--record", "/out/recording"]

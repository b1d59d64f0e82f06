# compose.yaml's three containers over mutual TLS with Zenoh access control
# (docs/security.md): each node has its own certificate from a test CA and
# accepts only the identities allowed to speak to it; no plain TCP link can be
# opened. The certificates and configs come from `teleop certs`, mounted
# read-only at /certs:
#
#   .venv/bin/teleop certs runs/compose-mtls/certs --robot r1 --slave-host slave --hosts netem --certs-path /certs
#   TELEOP_OUT=runs/compose-mtls docker compose -f compose.mtls.yaml up --abort-on-container-exit
#   .venv/bin/teleop demo --report-only --out runs/compose-mtls
#
# (--slave-host slave: netem connects to tls/slave:7447 and checks that name in the slave's certificate;
# --hosts netem: the master connects to tls/netem:7448 and checks that name in netem's.) Settings as in
# compose.yaml, plus TELEOP_CERTS, the host folder with the certificates [./runs/compose-mtls/certs]; the
# robot id must be the one the certificates were made for.

services:
  slave:
    image: "${TELEOP_IMAGE:-teleop-vpm:latest}"
    init: true
    stop_signal: SIGINT
    volumes:
      - "${TELEOP_OUT:-./runs/compose-mtls}:/out"
      - "${TELEOP_CERTS:-./runs/compose-mtls/certs}:/certs:ro"
    command: ["slave", "--robot", "${TELEOP_ROBOT:-r1}", "--scenario", "${TELEOP_SCENARIO:-paper}", "--zenoh-config", "/certs/slave-netem.json5", "--frames", "${TELEOP_FRAMES:-10}", "--status-every", "1", "--record", "/out/recording"]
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
      - "${TELEOP_OUT:-./runs/compose-mtls}:/out"
      - "${TELEOP_CERTS:-./runs/compose-mtls/certs}:/certs:ro"
    command: ["netem", "--robot", "${TELEOP_ROBOT:-r1}", "--slave-zenoh-config", "/certs/netem-slave.json5", "--master-zenoh-config", "/certs/netem-master.json5", "--delay", "${TELEOP_DELAY:-3}", "--status-every", "1", "--record", "/out/recording"]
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
      - "${TELEOP_OUT:-./runs/compose-mtls}:/out"
      - "${TELEOP_CERTS:-./runs/compose-mtls/certs}:/certs:ro"
    command: ["master", "--robot", "${TELEOP_ROBOT:-r1}", "--scenario", "${TELEOP_SCENARIO:-paper}", "--zenoh-config", "/certs/master-netem.json5", "--connect", "tls/netem:7448", "--duration", "${TELEOP_DURATION:-60}", "--wait-for-vision", "${TELEOP_VISION_WAIT:-16}", "--status-every", "1", "--record", "/out/recording"]

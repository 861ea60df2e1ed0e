# plant-server, flightsw and arc-bridge in three containers, wired as `arc-sitl run --secure`
# wires them on loopback (see bridge/tools/launcher.py):
#
#   plant-server  listens  tls/0.0.0.0:7447
#   flightsw      listens  tls/0.0.0.0:7448, connects to plant-server:7447
#   arc-bridge    connects to plant-server:7447 and flightsw:7448
#
# Secured (docs/security.md): the one-shot service "secrets" runs `arc-sitl secrets` before
# the flight, so every `up` gets a new certificate authority, certificates and passwords. It
# writes each node's into that node's own volume, and a node mounts only its own, read-only.
#
# Start-up order is enforced by liveliness tokens (--wait-for); depends_on only makes sure a
# container's hostname resolves before a peer connects to it, and that the secrets are
# written. Every process exits on its own when the flight ends. The log is written to the
# named volume "runs" at /runs/flight.mcap.
#
#   docker compose -f docker/compose.yaml up --build
#
# Profile "campaign": a Dask scheduler, two workers and a Monte Carlo campaign flown on them
# (bridge/tools/campaign/); results in the "runs" volume at /runs/campaign-vanguard-pi.
#
#   docker compose -f docker/compose.yaml --profile campaign up --build \
#       --exit-code-from campaign campaign

name: arc-sitl

x-image: &image
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: arc-sitl:latest
  restart: "no"

x-node: &node
  <<: *image
  networks: [sitl]

services:
  secrets:
    <<: *image
    network_mode: none  # it talks to no one
    volumes:
      - plant-server-secrets:/secrets/plant-server
      - flightsw-secrets:/secrets/flightsw
      - arc-bridge-secrets:/secrets/arc-bridge
    command:
      - arc-sitl
      - secrets
      - /secrets

  plant-server:
    <<: *node
    depends_on:
      secrets: {condition: service_completed_successfully}
    volumes:
      - plant-server-secrets:/secrets/plant-server:ro
    command:
      - plant-server
      - --scenario
      - vanguard
      - --mode
      - lockstep
      - --listen
      - tls/0.0.0.0:7447
      - --wait-for
      - flightsw
      - --wait-for
      - arc-bridge
      - --zenoh-config
      - /secrets/plant-server/zenoh.json5

  flightsw:
    <<: *node
    depends_on:
      secrets: {condition: service_completed_successfully}
      plant-server: {condition: service_started}
    volumes:
      - flightsw-secrets:/secrets/flightsw:ro
    command:
      - flightsw
      - --scenario
      - vanguard
      - --mode
      - lockstep
      - --anti-windup
      - conditional
      - --listen
      - tls/0.0.0.0:7448
      - --connect
      - tls/plant-server:7447
      - --wait-for
      - arc-bridge
      - --zenoh-config
      - /secrets/flightsw/zenoh.json5

  arc-bridge:
    <<: *node
    depends_on:
      secrets: {condition: service_completed_successfully}
      plant-server: {condition: service_started}
      flightsw: {condition: service_started}
    volumes:
      - runs:/runs
      - arc-bridge-secrets:/secrets/arc-bridge:ro
    command:
      - arc-bridge
      - --out
      - /runs/flight.mcap
      - --connect
      - tls/plant-server:7447
      - --connect
      - tls/flightsw:7448
      - --scenario
      - vanguard
      - --meta
      - scenario=vanguard
      - --meta
      - controller=pi-vanguard-scheduled
      - --meta
      - mode=lockstep
      - --meta
      - anti_windup=conditional
      - --meta
      - scenario_file=vanguard.toml
      - --meta
      - imu_rate_hz=100
      - --meta
      - fin_deg=
      - --zenoh-config
      - /secrets/arc-bridge/zenoh.json5

  dask-scheduler:
    <<: *node
    profiles: [campaign]
    command:
      - dask
      - scheduler
      - --host
      - 0.0.0.0
      - --port
      - "8786"
      - --no-dashboard

  dask-worker:
    <<: *node
    profiles: [campaign]
    depends_on: [dask-scheduler]
    deploy:
      replicas: 2  # one process each, one thread: the flight loop holds the GIL
    command:
      - dask
      - worker
      - tcp://dask-scheduler:8786
      - --nthreads
      - "1"
      - --no-dashboard

  campaign:
    <<: *node
    profiles: [campaign]
    depends_on: [dask-scheduler, dask-worker]
    volumes:
      - runs:/runs
    command:
      - arc-sitl
      - campaign
      - vanguard-pi
      - --scheduler
      - tcp://dask-scheduler:8786
      - --out
      - /runs/campaign-vanguard-pi
      - --resume
      - --keep-logs
      - worst:3
      - --no-progress

networks:
  sitl:
    internal: true  # the nodes talk only to each other

volumes:
  runs:
  plant-server-secrets:
  flightsw-secrets:
  arc-bridge-secrets:

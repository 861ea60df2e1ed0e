# plant-server, flightsw and arc-bridge in three containers, wired as `arc-sitl run` wires them
# on loopback (see bridge/tools/launcher.py):
#
#   plant-server  listens  tcp/0.0.0.0:7447
#   flightsw      listens  tcp/0.0.0.0:7448, connects to plant-server:7447
#   arc-bridge    connects to plant-server:7447 and flightsw:7448
#
# Start-up order is enforced by liveliness tokens (--wait-for); depends_on only makes sure a
# container's hostname resolves before a peer connects to it. Every process exits on its own
# when the flight ends. The log is written to the named volume "runs" at /runs/flight.mcap.
#
#   docker compose -f docker/compose.yaml up --build
#
# Profile "campaign": a Dask scheduler, two workers and a Monte Carlo campaign flown on them
# (bridge/tools/campaign/); results in the "runs" volume at /runs/campaign-vanguard-pi.
#
#   docker compose -f docker/compose.yaml --profile campaign up --build \
#       --exit-code-from campaign campaign

name: arc-sitl

x-node: &node
  build:
    context: ..
    dockerfile: docker/Dockerfile
  image: arc-sitl:latest
  restart: "no"
  networks: [sitl]

services:
  plant-server:
    <<: *node
    command:
      - plant-server
      - --scenario
      - vanguard
      - --mode
      - lockstep
      - --listen
      - tcp/0.0.0.0:7447
      - --wait-for
      - flightsw
      - --wait-for
      - arc-bridge

  flightsw:
    <<: *node
    depends_on: [plant-server]
    command:
      - flightsw
      - --scenario
      - vanguard
      - --mode
      - lockstep
      - --anti-windup
      - conditional
      - --listen
      - tcp/0.0.0.0:7448
      - --connect
      - tcp/plant-server:7447
      - --wait-for
      - arc-bridge

  arc-bridge:
    <<: *node
    depends_on: [plant-server, flightsw]
    volumes:
      - runs:/runs
    command:
      - arc-bridge
      - --out
      - /runs/flight.mcap
      - --connect
      - tcp/plant-server:7447
      - --connect
      - tcp/flightsw:7448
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

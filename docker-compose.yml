# Live demo: `docker compose up` (or `docker-compose up`), then open
#   http://localhost:9090/?url=rerun%2Bhttp%3A%2F%2Flocalhost%3A9876%2Fproxy
# in a browser (README, "docker compose").
#
# Four services, one image (Dockerfile): the netem proxy between the sensor node
# and the base station, and a Rerun web viewer that all three stream to, as one
# recording (RECORDING_ID). Parameters are environment variables with the defaults
# below, e.g.
#   SCENARIO=d CA_LOSS=0.5 SEED=7 docker compose up
# The base station stops by itself after the path end; the sensor node and the proxy stop
# when its base_summary.json is written (--stop-when), so that the robot does not run on
# with no commands; the viewer stays up. Traces and summaries go to ./runs/compose; `docker compose run --rm summarize`
# (or `wsn-ugv summarize runs/compose` on the host) writes summary.json there.
#
# Inside the containers the services bind 0.0.0.0 (that is what lets them talk
# across the compose network); only the viewer is published, on 127.0.0.1. The
# emulated network `wsn` is internal (no route off the machine); the viewer alone is
# also on `viewer`, which is what lets the engine publish its ports.
#
# Every datagram between the sensor node and the base station is authenticated with
# a pre-shared key, and the netem control endpoint takes a token: the one-shot
# `keygen` service writes both into ./runs/compose (auth.key, control.token, mode
# 0600) if they are not there yet, before the other services start. Replace them
# with your own (wsn-ugv keygen --force FILE) to rotate them.

x-image: &image
  build: .
  image: wsn-ugv:latest
  volumes:
    - ./runs/compose:/runs
  environment: &env
    WSN_UGV_RESOLVE_TIMEOUT: "30"
  # An init as PID 1 forwards SIGTERM (a bare PID 1 ignores it): `down` takes a
  # second, not the 10 s grace period.
  init: true
  networks: [wsn]

services:
  keygen:
    <<: *image
    command: wsn-ugv keygen --if-missing /runs/auth.key /runs/control.token

  netem:
    <<: *image
    depends_on:
      keygen: {condition: service_completed_successfully}
    command: >-
      wsn-ugv netem --transport ${TRANSPORT:-udp}
      --sensor-side 0.0.0.0:47101 --base-side 0.0.0.0:47102
      --sensor sensor_node:47100 --base base_station:47103
      --sc-eta ${SC_ETA:-0.015} --sc-phi ${SC_PHI:-0.025} --sc-cap ${SC_CAP:-0.095}
      --sc-loss ${SC_LOSS:-0.1}
      --ca-eta ${CA_ETA:-0.015} --ca-phi ${CA_PHI:-0.025} --ca-cap ${CA_CAP:-0.095}
      --ca-loss ${CA_LOSS:-0.3}
      --seed ${SEED:-1} --control 0.0.0.0:47104 --control-token-file /runs/control.token
      --trace /runs/netem.csv --stats /runs/netem_stats.json
      --duration ${DURATION:-40} --stop-when /runs/base_summary.json
      --rerun ${RERUN:-connect rerun+http://rerun:9876/proxy}
      --rerun-recording-id ${RECORDING_ID:-wsn-ugv-compose}

  base_station:
    <<: *image
    depends_on:
      keygen: {condition: service_completed_successfully}
      netem: {condition: service_started}
    command: >-
      wsn-ugv base --transport ${TRANSPORT:-udp}
      --listen 0.0.0.0:47103 --peer netem:47102 --key-file /runs/auth.key
      --scenario ${SCENARIO:-e} --out /runs
      --rerun ${RERUN:-connect rerun+http://rerun:9876/proxy}
      --rerun-recording-id ${RECORDING_ID:-wsn-ugv-compose}

  sensor_node:
    <<: *image
    depends_on:
      keygen: {condition: service_completed_successfully}
      netem: {condition: service_started}
      base_station: {condition: service_started}
    command: >-
      wsn-ugv sensor --transport ${TRANSPORT:-udp}
      --listen 0.0.0.0:47100 --peer netem:47101 --key-file /runs/auth.key
      --scenario ${SCENARIO:-e} --seed ${SEED:-1} --out /runs
      --start-delay 3 --duration ${DURATION:-40} --stop-when /runs/base_summary.json
      --rerun ${RERUN:-connect rerun+http://rerun:9876/proxy}
      --rerun-recording-id ${RECORDING_ID:-wsn-ugv-compose}

  rerun:
    <<: *image
    command: >-
      rerun --serve-web --bind 0.0.0.0 --port 9876 --web-viewer-port 9090
    networks: [wsn, viewer]
    ports:
      - "127.0.0.1:9090:9090"
      - "127.0.0.1:9876:9876"

  summarize:
    <<: *image
    profiles: [tools]
    command: wsn-ugv summarize /runs --scenario ${SCENARIO:-e}

networks:
  wsn:
    internal: true
  viewer: {}

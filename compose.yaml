# swarmlight as containers: a zenoh router and every service of the closed loop on the simulated arena, all from
# one image (Dockerfile), each joined to the router by its SWARM_* environment. The recorder writes
# ./recordings/session.mcap. `docker compose up --build`; stop with `docker compose down`.
#
# The services and their commands are the ones `swarmlight up --role pi` and `--role pc` run
# (swarmlight/topology.py; tests/test_compose.py checks that the two agree). The label swarmlight.role says which
# side of a two-machine site each service belongs to. The secured variant: compose.secure.yaml (docs/security.md);
# a tiled arena (four tile hosts and a PC): compose.tiles.yaml (docs/tiles.md).
name: swarmlight

x-service: &service
  build: .
  image: swarmlight:latest
  depends_on:
    router: {condition: service_started}
    calibrate: {condition: service_completed_successfully}
  restart: on-failure
  volumes: ["calib:/calib"]
  environment:
    SWARM_MODE: peer
    SWARM_CONNECT: tcp/router:7447
    SWARM_MULTICAST: "0"

services:
  router:
    # eclipse-zenoh's own router (zenohd), pinned: 1.10.1 is the newest 1.10 image tag seen published; the 1.10
    # series speaks one protocol, so it serves the eclipse-zenoh 1.10.2 sessions of the services
    image: eclipse/zenoh:1.10.1
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting"]
    ports: ["7447:7447"]
    restart: on-failure

  calibrate:
    # once: the projector-to-camera homography of the simulated arena, as `swarmlight up --sim` finds it
    build: .
    image: swarmlight:latest
    volumes: ["calib:/calib"]
    command: ["python", "-c", "from pathlib import Path; from swarmlight import config; from swarmlight.commands.up import calibrate_sim_projector; calibrate_sim_projector(config.load(), Path('/calib/projector.json'))"]

  record:
    <<: *service
    depends_on: [router]
    command: ["swarmlight", "record", "/recordings/session.mcap", "--lossless"]
    volumes: ["./recordings:/recordings"]
    labels: {swarmlight.role: pc}

  arena:
    <<: *service
    command: ["swarmlight", "service", "arena", "--lossless", "--set", "projector.calibration=\"/calib/projector.json\"",
              "--await", "capture,detect,protocol,project,mission,record"]
    labels: {swarmlight.role: pi}

  capture:
    <<: *service
    command: ["swarmlight", "service", "capture", "--lossless", "--set", "projector.calibration=\"/calib/projector.json\"",
              "--source", "arena"]
    labels: {swarmlight.role: pi}

  detect:
    <<: *service
    command: ["swarmlight", "service", "detect", "--lossless", "--set", "projector.calibration=\"/calib/projector.json\""]
    labels: {swarmlight.role: pc}

  protocol:
    <<: *service
    command: ["swarmlight", "service", "protocol", "--lossless", "--set", "projector.calibration=\"/calib/projector.json\""]
    labels: {swarmlight.role: pc}

  project:
    <<: *service
    command: ["swarmlight", "service", "project", "--lossless", "--set", "projector.calibration=\"/calib/projector.json\"",
              "--display", "null"]
    labels: {swarmlight.role: pi}

  mission:
    <<: *service
    command: ["swarmlight", "service", "mission", "--lossless", "--set", "projector.calibration=\"/calib/projector.json\""]
    labels: {swarmlight.role: pc}

volumes:
  calib: {}

# The secured variant of compose.yaml (docs/security.md): the router listens on TLS only, with the router's keys
# and access control, and every service joins it as a zenoh client with its own identity (SWARM_SECURE: its
# certificate, key and password from the keys folder, by the service's name). Make the keys first, then:
#
#   swarmlight keys make keys/          # its default --host names include "router", this file's router
#   docker compose -f compose.yaml -f compose.secure.yaml up --build
#
# Only what differs from compose.yaml is here; compose merges the two (tests/test_compose.py checks the result).
name: swarmlight

x-secure: &secure
  environment:
    SWARM_MODE: client
    SWARM_CONNECT: tls/router:7447
    SWARM_SECURE: /keys
  volumes: ["./keys:/keys:ro"]

services:
  router:
    # swarmlight's router (zenoh's router mode) reads the keys folder itself; port 7447 now speaks TLS only
    build: .
    image: swarmlight:latest
    command: ["swarmlight", "router", "--listen", "tls/0.0.0.0:7447", "--no-multicast"]
    environment: {SWARM_SECURE: /keys}
    volumes: ["./keys:/keys:ro"]

  record: *secure
  arena: *secure
  capture: *secure
  detect: *secure
  protocol: *secure
  project: *secure
  mission: *secure

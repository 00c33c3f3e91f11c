# A tiled arena as containers (docs/tiles.md): four tile hosts and one PC, as `swarmlight up --sim --tiles 2x2`
# spreads it over machines. `docker compose -f compose.tiles.yaml up --build`; stop with `docker compose -f
# compose.tiles.yaml down`.
#
# pc runs the simulated arena, fuse, the protocol, the mission and the recorder (./recordings/tiles.mcap), and the
# zenoh router the tiles join; tile-K runs tile K's capture, detect and project (`up --role tile:K`), as a camera's
# and a projector's own machine would. Each fits the tiles' calibration itself (the same config and seed give the
# same fit). A tile container that dies is started again (restart: on-failure); while it is gone the rest are
# served and its robots are reported lost (tests/test_tile_hosts.py runs this topology in network namespaces;
# tests/test_compose.py checks these commands against swarmlight/topology.py).
name: swarmlight-tiles

x-tile: &tile
  build: .
  image: swarmlight:latest
  depends_on: [pc]
  restart: on-failure
  labels: {swarmlight.role: tile}

services:
  pc:
    build: .
    image: swarmlight:latest
    command: ["swarmlight", "up", "--sim", "--tiles", "2x2", "--robots", "16", "--role", "pc",
              "--listen", "tcp/0.0.0.0:7447", "--record", "/recordings/tiles.mcap", "--no-view"]
    volumes: ["./recordings:/recordings"]
    ports: ["7447:7447"]
    labels: {swarmlight.role: pc}

  tile-0:
    <<: *tile
    command: ["swarmlight", "up", "--sim", "--tiles", "2x2", "--robots", "16", "--role", "tile:0",
              "--connect", "tcp/pc:7447", "--no-record", "--no-view"]

  tile-1:
    <<: *tile
    command: ["swarmlight", "up", "--sim", "--tiles", "2x2", "--robots", "16", "--role", "tile:1",
              "--connect", "tcp/pc:7447", "--no-record", "--no-view"]

  tile-2:
    <<: *tile
    command: ["swarmlight", "up", "--sim", "--tiles", "2x2", "--robots", "16", "--role", "tile:2",
              "--connect", "tcp/pc:7447", "--no-record", "--no-view"]

  tile-3:
    <<: *tile
    command: ["swarmlight", "up", "--sim", "--tiles", "2x2", "--robots", "16", "--role", "tile:3",
              "--connect", "tcp/pc:7447", "--no-record", "--no-view"]

# The formation demo as containers: a Zenoh router, the coordinator, the logger and one
# service per robot. Every service connects to the router explicitly (client mode,
# multicast off). Robots are one service each, not replicas: each needs its own id and
# start pose, and compose gives replicas no stable index to derive them from.
# The router enforces access control (zenoh/router.json5, from `formation acl`): each
# service logs in as itself and a robot may publish only under its own keys. The
# passwords here and in zenoh/credentials.txt are examples: change them.
# Run: docker compose up --build   (the MCAP lands in ./runs/compose.mcap)

x-formation: &formation
  image: formation:latest
  build: .
  restart: "no"
  depends_on:
    - router

x-env: &env
  FORMATION_FLEET: demo
  ZENOH_MODE: client
  ZENOH_CONNECT: tcp/router:7447,tcp/router2:7447
  FORMATION_SCENARIO: /app/examples/compose.toml

services:
  router:
    image: formation:latest
    build: .
    command: ["router", "--listen", "tcp/0.0.0.0:7447", "--config", "/app/zenoh/router.json5"]
    ports:
      - "7447:7447"

  # A second router linked to the first: every service is given both, and goes on
  # through this one if the first goes (docs/reliability.md).
  router2:
    image: formation:latest
    build: .
    command: ["router", "--listen", "tcp/0.0.0.0:7447", "--connect", "tcp/router:7447",
              "--config", "/app/zenoh/router.json5"]
    depends_on:
      - router

  coordinator:
    <<: *formation
    command: ["coordinator", "--scenario", "/app/examples/compose.toml"]
    environment:
      <<: *env
      ZENOH_USER: coordinator
      ZENOH_PASSWORD: change-me-coordinator

  logger:
    <<: *formation
    command: ["logger", "--out", "/data/compose.mcap"]
    volumes:
      - ./runs:/data
    environment:
      <<: *env
      ZENOH_USER: logger
      ZENOH_PASSWORD: change-me-logger

  r1:
    <<: *formation
    command: ["robot"]
    environment:
      <<: *env
      FORMATION_ID: r1
      ZENOH_USER: r1
      ZENOH_PASSWORD: change-me-r1

  r2:
    <<: *formation
    command: ["robot"]
    environment:
      <<: *env
      FORMATION_ID: r2
      ZENOH_USER: r2
      ZENOH_PASSWORD: change-me-r2

  r3:
    <<: *formation
    command: ["robot"]
    environment:
      <<: *env
      FORMATION_ID: r3
      ZENOH_USER: r3
      ZENOH_PASSWORD: change-me-r3

  r4:
    <<: *formation
    command: ["robot"]
    environment:
      <<: *env
      FORMATION_ID: r4
      ZENOH_USER: r4
      ZENOH_PASSWORD: change-me-r4

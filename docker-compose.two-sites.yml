# Two ground sites, their two Zenoh routers meshed, a fleet: laid over docker-compose.yml.
#
#   docker compose -f docker-compose.yml -f docker-compose.two-sites.yml up -d --build
#   curl -s 127.0.0.1:8000/robots              # the pose API front: every robot of the fleet
#   curl -s 127.0.0.1:8000/robots/r3/pose
#
# The robots (the simulator hosting PCSA_ROBOTS robots) stay on their own network's router,
# `zenoh-robot`; the link joins it and the ground network's `zenoh`. The ground station (two
# estimator shards, the pose API front, the teleop, the recorder, Foxglove) joins
# `zenoh-ground`, a second ground router that connects to `zenoh` over mutual TLS with the
# hub's certificate. No ground service talks to `zenoh`: every message crosses the link and
# then the router-to-router hop, as between a robot, its base station and a ground station.
# Each router checks its own clients against the access rules (docs/security.md).

x-ground: &ground
  PCSA_TELEOP_ZENOH_CONNECT: '["tls/zenoh-ground:7447"]'
  PCSA_ESTIMATOR_ZENOH_CONNECT: '["tls/zenoh-ground:7447"]'
  PCSA_RECORDER_ZENOH_CONNECT: '["tls/zenoh-ground:7447"]'
  PCSA_FOXGLOVE_ZENOH_CONNECT: '["tls/zenoh-ground:7447"]'
  PCSA_API_ZENOH_CONNECT: '["tls/zenoh-ground:7447"]'
  PCSA_API_ZENOH_TLS: /keys/tls

x-shard: &shard
  PCSA_ESTIMATOR_STATE_DIR: /state  # shared by the shards: a dead one's robots resume here
  PCSA_ESTIMATOR_MAX_ROBOTS: ${PCSA_ROBOTS:-4}

services:
  keys:
    command:
      ["keys", "init", "/keys", "--fleet", "${PCSA_ROBOTS:-4}", "--ground-hub-connect", "tls/zenoh:7447"]

  zenoh-ground:
    image: ${ZENOH_IMAGE:-docker.io/eclipse/zenoh:latest}
    command: ["-c", "/keys/zenohd-ground.json5"]
    init: true
    restart: unless-stopped
    volumes: ["keys:/keys:ro"]
    depends_on:
      zenoh:
        condition: service_started

  robot:
    environment:
      PCSA_ROBOT_ROBOTS: ${PCSA_ROBOTS:-4}

  teleop:
    environment:
      <<: *ground
      PCSA_TELEOP_ROBOTS: ${PCSA_ROBOTS:-4}

  estimator:
    environment:
      <<: [*ground, *shard]
      PCSA_ESTIMATOR_SHARD: estimator-1
    ports: !reset []  # the front answers on 8000 for every robot
    depends_on:
      zenoh-ground:
        condition: service_started

  estimator-2:  # the other shard: the same service, another name
    image: ${PCSA_IMAGE:-localhost/pcsa-link:latest}
    pull_policy: never
    init: true
    restart: on-failure
    command: ["estimator"]
    environment:
      <<: [*ground, *shard]
      PCSA_ESTIMATOR_ZENOH_TLS: /keys/tls
      PCSA_ESTIMATOR_HOST: 0.0.0.0
      PCSA_ESTIMATOR_SCENARIO: ${PCSA_SCENARIO:-bailey-webmap}
      PCSA_ESTIMATOR_ALGORITHM: ${PCSA_ALGORITHM:-pcsa-fastslam2}
      PCSA_ESTIMATOR_PARTICLES: ${PCSA_PARTICLES:-100}
      PCSA_ESTIMATOR_KEYS: /keys
      PCSA_ESTIMATOR_SHOW_TRUTH: "true"
      PCSA_ESTIMATOR_SHARD: estimator-2
      PCSA_HEALTHCHECK: http://127.0.0.1:8000/healthz
    volumes: ["estimator-state:/state", "keys:/keys:ro"]
    depends_on:
      estimator:
        condition: service_healthy

  api:
    image: ${PCSA_IMAGE:-localhost/pcsa-link:latest}
    pull_policy: never
    init: true
    restart: on-failure
    command: ["api"]
    environment:
      <<: *ground
      PCSA_API_HOST: 0.0.0.0
      PCSA_HEALTHCHECK: http://127.0.0.1:8000/healthz
    ports: ["127.0.0.1:${PCSA_API_PORT:-8000}:8000"]
    volumes: ["keys:/keys:ro"]
    depends_on:
      estimator:
        condition: service_healthy

  recorder:
    environment:
      <<: *ground

  foxglove:
    environment:
      <<: *ground

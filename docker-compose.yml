# pcsa-link: the whole stack, one container per service, all from one image.
#
#   docker compose up -d --build          # start (add --profile record to record to ./recordings)
#   curl -s 127.0.0.1:8000/robots/r1/pose
#   docker compose down
#
# Settings are PCSA_<SERVICE>_* environment variables (see `pcsa-link <service> --help`);
# the defaults below can be changed from the shell or a .env file (PCSA_SCENARIO,
# PCSA_ALGORITHM, PCSA_TIME_SCALE, PCSA_UPLINK, PCSA_DOWNLINK, and for ROS 2 mode
# PCSA_PROTOCOL=ros2 with PCSA_CLOCK_OFFSET_BOUND=0.1 and PCSA_ROS_DOMAIN). The APIs are published on
# the host's loopback only. ZENOH_IMAGE replaces the Zenoh router image; where no registry is
# reachable, ci/compose.local-hub.yml puts pcsa-link's own hub in its place.

# Every service runs the one image that the link service builds: compose builds it once (with
# a build section on each service it would build the same image once per service).
x-pcsa: &pcsa
  image: ${PCSA_IMAGE:-localhost/pcsa-link:latest}
  pull_policy: never  # built here, never pulled
  init: true  # tini as PID 1: SIGTERM reaches the service, `down` takes a second, not 10 s
  restart: on-failure
  depends_on:
    zenoh:
      condition: service_started

# Two Zenoh networks, as across a real radio: the robot's (`zenoh-robot`: the robot simulator
# alone) and the ground's (`zenoh`: every other service); the link joins both and is the only
# path between them, every key unchanged. Every service joins its hub over mutual TLS with its
# own certificate from the keys volume; each hub lets each identity publish and subscribe
# only its own keys (docs/security.md), and the ground's admits no robot.
x-zenoh-client: &zenoh-client
  PCSA_LINK_GROUND_CONNECT: '["tls/zenoh:7447"]'
  PCSA_LINK_ROBOT_CONNECT: '["tls/zenoh-robot:7447"]'
  PCSA_ROBOT_ZENOH_CONNECT: '["tls/zenoh-robot:7447"]'
  PCSA_TELEOP_ZENOH_CONNECT: '["tls/zenoh:7447"]'
  PCSA_ESTIMATOR_ZENOH_CONNECT: '["tls/zenoh:7447"]'
  PCSA_RECORDER_ZENOH_CONNECT: '["tls/zenoh:7447"]'
  PCSA_LINK_GROUND_TLS: /keys/tls
  PCSA_LINK_ROBOT_TLS: /keys/tls
  PCSA_ROBOT_ZENOH_TLS: /keys/tls
  PCSA_TELEOP_ZENOH_TLS: /keys/tls
  PCSA_ESTIMATOR_ZENOH_TLS: /keys/tls
  PCSA_RECORDER_ZENOH_TLS: /keys/tls
  PCSA_FOXGLOVE_ZENOH_CONNECT: '["tls/zenoh:7447"]'
  PCSA_FOXGLOVE_ZENOH_TLS: /keys/tls
  # the protocol (PCSA_PROTOCOL=ros2: ROS 2's messages on rmw_zenoh's keys, docs/ros2.md),
  # which needs the robot's and the teleop's clocks' bound (PCSA_CLOCK_OFFSET_BOUND=0.1 for
  # containers on one host's clock); `null` leaves it unset, as our protocol learns it
  PCSA_LINK_PROTOCOL: ${PCSA_PROTOCOL:-pcsa}
  PCSA_ROBOT_PROTOCOL: ${PCSA_PROTOCOL:-pcsa}
  PCSA_TELEOP_PROTOCOL: ${PCSA_PROTOCOL:-pcsa}
  PCSA_ESTIMATOR_PROTOCOL: ${PCSA_PROTOCOL:-pcsa}
  PCSA_RECORDER_PROTOCOL: ${PCSA_PROTOCOL:-pcsa}
  PCSA_LINK_ROS_DOMAIN: ${PCSA_ROS_DOMAIN:-0}
  PCSA_ROBOT_ROS_DOMAIN: ${PCSA_ROS_DOMAIN:-0}
  PCSA_TELEOP_ROS_DOMAIN: ${PCSA_ROS_DOMAIN:-0}
  PCSA_ESTIMATOR_ROS_DOMAIN: ${PCSA_ROS_DOMAIN:-0}
  PCSA_RECORDER_ROS_DOMAIN: ${PCSA_ROS_DOMAIN:-0}
  PCSA_ROBOT_CLOCK_OFFSET_BOUND: ${PCSA_CLOCK_OFFSET_BOUND:-null}
  PCSA_TELEOP_CLOCK_OFFSET_BOUND: ${PCSA_CLOCK_OFFSET_BOUND:-null}

services:
  zenoh:
    # the ground network's router: the official zenohd with the config `keys init` wrote
    # into the keys volume: mutual TLS on 7447 and access control; our clients are
    # eclipse-zenoh 1.10, so pin ZENOH_IMAGE to a 1.x release when you deploy
    image: ${ZENOH_IMAGE:-docker.io/eclipse/zenoh:latest}
    command: ["-c", "/keys/zenohd.json5"]
    init: true
    restart: unless-stopped
    volumes: ["keys:/keys:ro"]
    depends_on:
      keys:
        condition: service_completed_successfully

  zenoh-robot:
    # the robot network's router: the robots and the link only (zenohd-robot.json5)
    image: ${ZENOH_IMAGE:-docker.io/eclipse/zenoh:latest}
    command: ["-c", "/keys/zenohd-robot.json5"]
    init: true
    restart: unless-stopped
    volumes: ["keys:/keys:ro"]
    depends_on:
      keys:
        condition: service_completed_successfully

  # The signing keys of the operator and the robot, a CA with a certificate per service, and
  # the hub's config, made once into a volume (kept across runs; `docker compose down -v`
  # makes fresh ones). Bring your own with a bind mount on /keys.
  keys:
    <<: *pcsa
    command: ["keys", "init", "/keys", "--robots", "r1"]
    restart: "no"
    volumes: ["keys:/keys"]
    depends_on: {}

  link:
    <<: *pcsa
    build:
      context: .
      args:
        BASE_IMAGE: ${BASE_IMAGE:-docker.io/library/python:3.11-slim-bookworm}
    command: ["link"]
    environment:
      <<: *zenoh-client
      PCSA_LINK_HOST: 0.0.0.0
      PCSA_LINK_UPLINK: ${PCSA_UPLINK:-perfect}
      PCSA_LINK_DOWNLINK: ${PCSA_DOWNLINK:-perfect}
      PCSA_HEALTHCHECK: http://127.0.0.1:8001/healthz
    ports: ["127.0.0.1:${PCSA_LINK_PORT:-8001}:8001"]
    volumes: ["keys:/keys:ro"]
    depends_on:
      zenoh:
        condition: service_started
      zenoh-robot:
        condition: service_started

  estimator:
    <<: *pcsa
    command: ["estimator"]
    environment:
      <<: *zenoh-client
      PCSA_ESTIMATOR_HOST: 0.0.0.0
      PCSA_ESTIMATOR_SCENARIO: ${PCSA_SCENARIO:-bailey-webmap}
      PCSA_ESTIMATOR_ALGORITHM: ${PCSA_ALGORITHM:-pcsa-fastslam2}
      PCSA_ESTIMATOR_PARTICLES: ${PCSA_PARTICLES:-100}
      PCSA_ESTIMATOR_STATE_DIR: /state  # a restarted estimator resumes its filters
      PCSA_ESTIMATOR_KEYS: /keys  # verifies the robot's signed telemetry
      PCSA_ESTIMATOR_SHOW_TRUTH: "true"  # the simulator's true path on the live map
      PCSA_HEALTHCHECK: http://127.0.0.1:8000/healthz
    ports: ["127.0.0.1:${PCSA_API_PORT:-8000}:8000"]
    volumes: ["estimator-state:/state", "keys:/keys:ro"]
    depends_on:
      link:
        condition: service_healthy
      keys:
        condition: service_completed_successfully

  recorder:
    <<: *pcsa
    command: ["record", "--output", "/recordings"]
    profiles: ["record"]
    environment:
      <<: *zenoh-client
      PCSA_RECORDER_ESTIMATOR_URL: http://estimator:8000
      PCSA_RECORDER_LINK_URL: http://link:8001
    volumes: ["${PCSA_RECORDINGS:-./recordings}:/recordings", "keys:/keys:ro"]
    user: "0:0"  # writes into the host's ./recordings, whoever owns it
    depends_on:
      estimator:
        condition: service_healthy

  # the live run for Foxglove: connect it to ws://127.0.0.1:8765
  foxglove:
    <<: *pcsa
    command: ["foxglove", "--host", "0.0.0.0"]
    environment:
      <<: *zenoh-client
      PCSA_HEALTHCHECK: tcp://127.0.0.1:8765
    ports: ["127.0.0.1:${PCSA_FOXGLOVE_PORT:-8765}:8765"]
    volumes: ["keys:/keys:ro"]
    depends_on:
      estimator:
        condition: service_healthy

  robot:
    <<: *pcsa
    command: ["robot"]
    environment:
      <<: *zenoh-client
      PCSA_ROBOT_SCENARIO: ${PCSA_SCENARIO:-bailey-webmap}
      PCSA_ROBOT_TIME_SCALE: ${PCSA_TIME_SCALE:-1}
      PCSA_ROBOT_KEYS: /keys  # obeys only the operator's signed commands
    volumes: ["keys:/keys:ro"]
    depends_on:
      zenoh-robot:
        condition: service_started
      estimator:
        condition: service_healthy

  teleop:
    <<: *pcsa
    command: ["teleop", "--auto-rearm"]
    environment:
      <<: *zenoh-client
      PCSA_TELEOP_SCENARIO: ${PCSA_SCENARIO:-bailey-webmap}
      PCSA_TELEOP_TIME_SCALE: ${PCSA_TIME_SCALE:-1}
      PCSA_TELEOP_KEYS: /keys  # signs its commands
    volumes: ["keys:/keys:ro"]
    depends_on:
      robot:
        condition: service_started

volumes:
  keys:
  estimator-state:

# Where the eclipse/zenoh image cannot be pulled (no registry here): pcsa-link's own hub, a
# Python Zenoh session in router mode, from the same image, with the same config as zenohd
# (mutual TLS and access control, from the keys volume).
services:
  zenoh:
    image: ${PCSA_IMAGE:-localhost/pcsa-link:latest}
    pull_policy: never  # the image the link service builds
    init: true
    command: ["hub", "--zenoh-config", "/keys/zenohd.json5"]  # the file zenohd would take
    environment:
      PCSA_HEALTHCHECK: tcp://127.0.0.1:7447

  zenoh-robot:
    image: ${PCSA_IMAGE:-localhost/pcsa-link:latest}
    pull_policy: never
    init: true
    command: ["hub", "--zenoh-config", "/keys/zenohd-robot.json5"]
    environment:
      PCSA_HEALTHCHECK: tcp://127.0.0.1:7447

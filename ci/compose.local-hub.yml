# Where the eclipse/zenoh image cannot be pulled (no registry here): pcsa-link's own hub, a
# Python Zenoh session in router mode, from the same image, listening on the container network.
services:
  zenoh:
    image: ${PCSA_IMAGE:-localhost/pcsa-link:latest}
    pull_policy: never  # the image the link service builds
    init: true
    command: ["hub", "--listen", "tcp/0.0.0.0:7447"]
    environment:
      PCSA_HEALTHCHECK: tcp://127.0.0.1:7447

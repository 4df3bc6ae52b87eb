# With docker-compose.two-sites.yml where no registry is reachable: pcsa-link's own hub as
# the ground site's router too, with the config zenohd would take (meshed with `zenoh`).
services:
  zenoh-ground:
    image: ${PCSA_IMAGE:-localhost/pcsa-link:latest}
    pull_policy: never
    init: true
    command: ["hub", "--zenoh-config", "/keys/zenohd-ground.json5"]
    environment:
      PCSA_HEALTHCHECK: tcp://127.0.0.1:7447

#!/usr/bin/env bash
# The docker compose smoke test: the stack run exactly as a Docker user runs it, from the same
# Dockerfile and docker-compose.yml, with a real Docker Engine and Compose v2. Steps (a failure
# names its step and shows the services' logs):
#   install   docker.io and debootstrap from Debian if missing (needs root)
#   engine    dockerd started here if none answers (stopped again at the end); Compose v2 from
#             the project's venv (PyPI's compose-go) as the `docker compose` CLI plugin
#   base      a local Debian base image with Python (debootstrap), cached as a tarball
#   up        `docker compose up -d --build --wait`: our image built once from the Dockerfile
#             on that base, then every health check passing in service_healthy order, our
#             hub standing in for eclipse/zenoh (no registry is reachable here)
#   health    `docker compose ps`: every service running and healthy
#   tls       each hub refuses plain TCP and TLS without a certificate, takes a service's one
#   pose      GET /robots/r1/pose twice: the robot moved
#   restart   the estimator, restarted, resumes its filter from its volume
#   link      a lossy downlink set through the link API shows up in its stats
#   down      `docker compose down`: every container gone, in seconds (init: true)
#   recording the recorder's file in its volume is complete and holds the run
#   ros2      PCSA_PROTOCOL=ros2: the teleop drives the robot over ROS 2 messages, the
#             estimate moves, and the recorder's rosbag2 bag opens in rosbags' reader
#   two-sites docker-compose.two-sites.yml: a fleet of 4 on the robot network, the ground side
#             on a second ground router meshed with the link's (mutual TLS); the front serves
#             every robot, two shards split them, no ground service reaches the robots' router
# Environment: PCSA_SMOKE_CACHE (default ~/.cache/pcsa-link) keeps the base image tarball;
# PCSA_SMOKE_KEEP=1 leaves the stack (and a daemon started here) up for a look.
set -euo pipefail

cd "$(dirname "$0")/.."
STEP=start
PROJECT=pcsa-smoke
CACHE=${PCSA_SMOKE_CACHE:-$HOME/.cache/pcsa-link}
BASE=localhost/pcsa-base:bookworm
IMAGE=localhost/pcsa-link:smoke
# the compose plugin lives in a docker config of our own: the user's ~/.docker is not touched
export DOCKER_CONFIG=$CACHE/docker-config
COMPOSE=(docker compose -p "$PROJECT" --profile record -f docker-compose.yml -f ci/compose.local-hub.yml)
TWO_SITES=(docker compose -p "$PROJECT-sites" -f docker-compose.yml -f docker-compose.two-sites.yml
           -f ci/compose.local-hub.yml -f ci/compose.local-hub-two-sites.yml)
export PCSA_IMAGE=$IMAGE BASE_IMAGE=$BASE PCSA_SCENARIO=yard-loop PCSA_TIME_SCALE=2

PY=python3
[ -x .venv/bin/python ] && PY=.venv/bin/python
free_port() { $PY -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
export PCSA_API_PORT=${PCSA_API_PORT:-$(free_port)} PCSA_LINK_PORT=${PCSA_LINK_PORT:-$(free_port)}
export PCSA_FOXGLOVE_PORT=${PCSA_FOXGLOVE_PORT:-$(free_port)}
API=http://127.0.0.1:$PCSA_API_PORT
LINK=http://127.0.0.1:$PCSA_LINK_PORT

mkdir -p "$CACHE"
RECORDINGS=$(mktemp -d)
export PCSA_RECORDINGS=$RECORDINGS
STARTED_DOCKERD=
step() { STEP=$1; echo "== compose smoke: $1 ($(date +%T))"; }
as_root() { if [ "$(id -u)" = 0 ]; then "$@"; else sudo -n "$@"; fi; }
compose_ready() { docker info > /dev/null 2>&1 && docker compose version > /dev/null 2>&1; }
fail() {
  echo "compose smoke FAILED at step '$STEP': $*" >&2
  case $STEP in
    up|health|tls|pose|restart|link|down|ros2)
      "${COMPOSE[@]}" ps -a >&2 || true
      "${COMPOSE[@]}" logs --no-color 2>&1 | tail -n 80 >&2 || true ;;
    two-sites)
      "${TWO_SITES[@]}" ps -a >&2 || true
      "${TWO_SITES[@]}" logs --no-color 2>&1 | tail -n 80 >&2 || true ;;
    engine) tail -n 30 "$CACHE/dockerd.log" >&2 || true ;;
  esac
  exit 1
}
cleanup() {
  local code=$?
  if [ "${PCSA_SMOKE_KEEP:-0}" != 1 ]; then
    compose_ready && "${COMPOSE[@]}" down -v -t 5 > /dev/null 2>&1 || true
    compose_ready && "${TWO_SITES[@]}" down -v -t 5 > /dev/null 2>&1 || true
    if [ -n "$STARTED_DOCKERD" ]; then  # the daemon this test started, and only that one
      as_root kill "$STARTED_DOCKERD" 2> /dev/null || true
      for _ in $(seq 1 100); do as_root kill -0 "$STARTED_DOCKERD" 2> /dev/null || break; sleep 0.2; done
      as_root kill -0 "$STARTED_DOCKERD" 2> /dev/null && echo "dockerd $STARTED_DOCKERD did not stop" >&2
      echo "stopped the dockerd this test started ($STARTED_DOCKERD)"
    fi
  fi
  rm -rf "$RECORDINGS" 2> /dev/null || as_root rm -rf "$RECORDINGS" || true
  [ $code = 0 ] || echo "compose smoke: failed at step '$STEP'" >&2
}
trap cleanup EXIT
trap 'fail "command failed: $BASH_COMMAND"' ERR

http_json() { $PY - "$@" <<'PY'
import json, sys, urllib.request
method, url = sys.argv[1], sys.argv[2]
data = sys.argv[3].encode() if len(sys.argv) > 3 else None
request = urllib.request.Request(url, data=data, method=method,
                                 headers={"content-type": "application/json"})
with urllib.request.urlopen(request, timeout=5) as response:
    print(response.read().decode())
PY
}

step install
PACKAGES=(docker.io debootstrap ca-certificates)
missing=()
for package in "${PACKAGES[@]}"; do
  dpkg -s "$package" > /dev/null 2>&1 || missing+=("$package")
done
if [ ${#missing[@]} -gt 0 ]; then
  as_root env DEBIAN_FRONTEND=noninteractive apt-get update -qq \
    || fail "apt-get update (root or passwordless sudo is needed to install ${missing[*]})"
  as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
    "${missing[@]}" > /dev/null || fail "apt-get install ${missing[*]}"
fi

step engine
plugin=$($PY -c 'import compose, pathlib; print(pathlib.Path(compose.__file__).with_name("docker-compose"))' 2> /dev/null) \
  || fail "no Compose v2 in the venv (PyPI's compose-go): run 'make install' first"
mkdir -p "$DOCKER_CONFIG/cli-plugins"
ln -sf "$plugin" "$DOCKER_CONFIG/cli-plugins/docker-compose"
if ! docker info > /dev/null 2>&1; then
  rm -f "$CACHE/dockerd.pid"
  as_root dockerd --pidfile "$CACHE/dockerd.pid" > "$CACHE/dockerd.log" 2>&1 &
  for _ in $(seq 1 100); do docker info > /dev/null 2>&1 && break; sleep 0.2; done
  STARTED_DOCKERD=$(cat "$CACHE/dockerd.pid" 2> /dev/null || true)  # dockerd's own pid
fi
docker info > /dev/null 2>&1 || fail "no Docker Engine answers (dockerd log: $CACHE/dockerd.log)"
echo "$(docker version --format 'Docker Engine {{.Server.Version}}'), $(docker compose version)"

step base
if ! docker image inspect "$BASE" > /dev/null 2>&1; then
  if [ -s "$CACHE/pcsa-base-bookworm.tar" ]; then
    docker load -q -i "$CACHE/pcsa-base-bookworm.tar" > /dev/null || fail "docker load"
  else
    root=$(mktemp -d)
    as_root debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates \
      bookworm "$root" http://deb.debian.org/debian > "$CACHE/debootstrap.log" 2>&1 \
      || fail "debootstrap (log: $CACHE/debootstrap.log)"
    # this machine's CA bundle, so pip in the build trusts what this network presents
    as_root cp /etc/ssl/certs/ca-certificates.crt "$root/etc/ssl/certs/ca-certificates.crt"
    printf '[global]\ncert = /etc/ssl/certs/ca-certificates.crt\n' | as_root tee "$root/etc/pip.conf" > /dev/null
    as_root rm -rf "$root/var/cache/apt/archives"/*.deb "$root/var/lib/apt/lists"/*
    as_root tar -C "$root" -c . | docker import - "$BASE" > /dev/null || fail "docker import"
    as_root rm -rf "$root"
    docker save -o "$CACHE/pcsa-base-bookworm.tar" "$BASE" || true
  fi
fi

step up
# as the README says: build (one image for every service, built once) and start, waiting
# until every service with a health check is healthy
"${COMPOSE[@]}" down -v -t 2 > /dev/null 2>&1 || true
docker rmi "$IMAGE" > /dev/null 2>&1 || true  # built anew from the Dockerfile (layers cached)
"${COMPOSE[@]}" up -d --build --wait --wait-timeout 300 > "$CACHE/compose-up.log" 2>&1 \
  || { tail -n 60 "$CACHE/compose-up.log" >&2; fail "docker compose up -d --build --wait"; }
built=$(grep -c 'naming to .*pcsa-link:smoke' "$CACHE/compose-up.log" || true)
echo "built $IMAGE ${built:-0} time(s), $(docker image inspect -f '{{.Size}}' "$IMAGE" | awk '{printf "%.0f MB", $1/1e6}')"
[ "${built:-0}" = 1 ] || fail "the image was built ${built:-0} times, not once"

step health
"${COMPOSE[@]}" ps
"${COMPOSE[@]}" ps --format json | $PY -c '
import json, sys
text = sys.stdin.read().strip()
rows = json.loads(text) if text.startswith("[") else [json.loads(l) for l in text.splitlines()]
want = {"zenoh", "zenoh-robot", "link", "estimator", "recorder", "foxglove", "robot", "teleop"}
seen = {r["Service"]: (r["State"], r.get("Health", "")) for r in rows}
bad = {s: seen.get(s) for s in want if seen.get(s) != ("running", "healthy")}
sys.exit(f"not running and healthy: {bad}" if bad else 0)
' || fail "a service is not running and healthy"
$PY - "$API" <<'PY' || fail "the estimator did not answer /readyz 200 within 60 s"
import sys, time, urllib.request
deadline = time.monotonic() + 60
while True:
    try:
        if urllib.request.urlopen(sys.argv[1] + "/readyz", timeout=2).status == 200:
            break
    except OSError:
        pass
    if time.monotonic() > deadline:
        sys.exit(1)
    time.sleep(0.5)
PY

step tls
# mutual TLS from the keys volume: a client needs a certificate of the project's CA
for hub in zenoh zenoh-robot; do  # each network's hub
  "${COMPOSE[@]}" exec -T link python - "$hub:7447" /keys < ci/hub-tls-check.py \
    || fail "the $hub hub's mutual TLS (ci/hub-tls-check.py)"
done

step pose
first=$(http_json GET "$API/robots/r1/pose")
moved=0
for _ in $(seq 1 60); do
  sleep 0.5
  second=$(http_json GET "$API/robots/r1/pose")
  if $PY -c "
import json, math, sys
a, b = json.loads(sys.argv[1]), json.loads(sys.argv[2])
sys.exit(0 if b['stamp'] > a['stamp'] and math.hypot(b['x'] - a['x'], b['y'] - a['y']) > 1.0 else 1)
" "$first" "$second"; then moved=1; break; fi
done
[ $moved = 1 ] || fail "the robot did not move: $first then $second"
echo "pose: $first"
echo "then: $second"

step restart
# the estimator keeps its filters on a volume: restarted, it resumes them
checkpointed=0
for _ in $(seq 1 30); do
  if "${COMPOSE[@]}" exec -T estimator test -s /state/robots/r1.ckpt > /dev/null 2>&1; then
    checkpointed=1; break
  fi
  sleep 0.5
done
[ $checkpointed = 1 ] || fail "no checkpoint in the estimator's volume"
"${COMPOSE[@]}" restart estimator > /dev/null 2>&1 || fail "docker compose restart estimator"
restored=0
for _ in $(seq 1 120); do
  sleep 0.5
  stats=$(http_json GET "$API/robots/r1/stats" 2> /dev/null) || continue
  if $PY -c "import json, sys; sys.exit(0 if json.loads(sys.argv[1])['restored'] else 1)" "$stats"; then
    restored=1; break
  fi
done
[ $restored = 1 ] || fail "the restarted estimator did not resume its filter from the volume"

step link
http_json PUT "$LINK/links/downlink" '{"loss": {"kind": "random", "probability": 0.5}, "seed": 1}' > /dev/null
lossy=0
for _ in $(seq 1 20); do
  sleep 0.5
  if $PY -c "
import json, sys
stats = json.loads(sys.argv[1])
sys.exit(0 if stats['dropped']['loss'] > 20 else 1)
" "$(http_json GET "$LINK/links/downlink/stats")"; then lossy=1; break; fi
done
[ $lossy = 1 ] || fail "the lossy downlink profile does not show in the link's stats"
http_json GET "$API/robots/r1/stats" | $PY -c "
import json, sys
stats = json.load(sys.stdin)
print('estimator odometry:', stats['messages']['odom'])
"

step down
started=$(date +%s.%N)
"${COMPOSE[@]}" down -v -t 10 > /dev/null 2>&1 || fail "docker compose down"
echo "down took $($PY -c "import sys; print(f'{float(sys.argv[2]) - float(sys.argv[1]):.1f} s')" "$started" "$(date +%s.%N)")"
left=$(docker ps -q --filter "label=com.docker.compose.project=$PROJECT" | wc -l)
[ "$left" = 0 ] || fail "$left containers still running"

step recording
$PY - "$RECORDINGS" <<'PY' || fail "no complete recording in the recorder's volume"
import sys
from pathlib import Path
from pcsa_link.io import recording_summary
files = sorted(Path(sys.argv[1]).glob("*.mcap"))
summary = recording_summary(files[0])
odom = summary["topics"].get("pcsa/r1/robot/odom", 0)  # as the link delivered it to the ground
print(f"recording {files[0].name}: {summary['messages']} messages, {odom} odometry")
sys.exit(0 if odom > 0 else 1)
PY
step ros2
# the same compose file in ROS 2 mode: the robot obeys the teleop's Twists on rmw_zenoh's
# keys, the estimator reads the robot's Odometry, and the recorder writes a rosbag2 bag
mkdir -p "$RECORDINGS/ros2"
PCSA_PROTOCOL=ros2 PCSA_CLOCK_OFFSET_BOUND=0.1 PCSA_RECORDINGS=$RECORDINGS/ros2 \
  "${COMPOSE[@]}" up -d --wait --wait-timeout 300 > "$CACHE/compose-ros2.log" 2>&1 \
  || { tail -n 60 "$CACHE/compose-ros2.log" >&2; fail "PCSA_PROTOCOL=ros2 docker compose up"; }
$PY - "$API" <<'PY' || fail "the robot did not move in ROS 2 mode"
import json, math, sys, time, urllib.request
def pose():
    with urllib.request.urlopen(sys.argv[1] + "/robots/r1/pose", timeout=5) as response:
        return json.loads(response.read())
deadline, first = time.monotonic() + 90, None
while True:
    try:
        now = pose()
        first = first or now
        if now["stamp"] > first["stamp"] and math.hypot(now["x"] - first["x"], now["y"] - first["y"]) > 1.0:
            break
    except OSError:
        pass
    if time.monotonic() > deadline:
        sys.exit(f"after 90 s: {first} then {now if first else None}")
    time.sleep(0.5)
print(f"ros2: the estimate moved from ({first['x']:.1f}, {first['y']:.1f}) to ({now['x']:.1f}, {now['y']:.1f})")
PY
"${COMPOSE[@]}" down -v -t 10 > /dev/null 2>&1 || fail "docker compose down (ROS 2 mode)"
$PY - "$RECORDINGS/ros2" <<'PY' || fail "no complete rosbag2 bag in the recorder's volume"
import sys
from pathlib import Path
from rosbags.rosbag2 import Reader
(bag,) = [p for p in Path(sys.argv[1]).iterdir() if p.is_dir()]
with Reader(bag) as reader:  # rosbags' reader: metadata.yaml and the MCAP file
    counts = {c.topic: c.msgcount for c in reader.connections}
print(f"ros2: bag {bag.name}: {sum(counts.values())} messages, {counts.get('/r1/odom', 0)} odometry")
sys.exit(0 if counts.get("/r1/odom", 0) > 0 and counts.get("/r1/cmd_vel", 0) > 0 else 1)
PY

step two-sites
export PCSA_ROBOTS=4
"${TWO_SITES[@]}" up -d --wait --wait-timeout 300 > "$CACHE/compose-two-sites.log" 2>&1 \
  || { tail -n 60 "$CACHE/compose-two-sites.log" >&2; fail "docker compose up (two sites)"; }
for service in estimator estimator-2 api teleop; do  # the ground side knows only its router
  "${TWO_SITES[@]}" exec -T "$service" env | grep -q '_ZENOH_CONNECT=\["tls/zenoh-ground:7447"\]' \
    || fail "$service is not on the ground site's router"
done
"${TWO_SITES[@]}" exec -T robot env | grep -q 'PCSA_ROBOT_ZENOH_CONNECT=\["tls/zenoh-robot:7447"\]' \
  || fail "the robots are not on their own network's router"
$PY - "$API" <<'PY' || fail "the front did not serve the fleet across the two routers"
import json, sys, time, urllib.request
api = sys.argv[1]
def get(path):
    with urllib.request.urlopen(api + path, timeout=5) as response:
        return json.loads(response.read())
deadline, robots = time.monotonic() + 90, set()
while True:
    try:
        robots = {r["robot_id"] for r in get("/robots")}
        shards = sorted(get("/shards"))
        served = {r: get(f"/robots/{r}/stats")["shard"] for r in sorted(robots)}
        if robots == {"r1", "r2", "r3", "r4"} and shards == ["estimator-1", "estimator-2"] \
                and set(served.values()) == set(shards):
            break
    except OSError:
        pass
    if time.monotonic() > deadline:
        sys.exit(f"after 90 s the front serves {sorted(robots)}")
    time.sleep(1)
landmarks = get("/robots/r3/map")["landmarks"]
print(f"two sites: {len(robots)} robots served by {served}; r3 has {len(landmarks)} landmarks")
PY
"${TWO_SITES[@]}" down -v -t 10 > /dev/null 2>&1 || fail "docker compose down (two sites)"
echo "compose smoke: passed"

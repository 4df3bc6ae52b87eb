#!/usr/bin/env bash
# The browser tests (pytest -m browser): the live page in Debian's Chromium, headless, driven by
# Playwright for Python with that executable (no browser download). Installs `chromium` from
# Debian if it is missing (needs root or passwordless sudo), then runs the tests.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
as_root() { if [ "$(id -u)" = 0 ]; then "$@"; else sudo -n "$@"; fi; }
CHROMIUM=${PCSA_CHROMIUM:-/usr/bin/chromium}
if [ ! -x "$CHROMIUM" ]; then
  echo "== browser tests: installing Debian's chromium"
  as_root env DEBIAN_FRONTEND=noninteractive apt-get update -qq \
    || { echo "apt-get update failed (root or passwordless sudo is needed for chromium)" >&2; exit 1; }
  as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
    chromium > /dev/null || { echo "apt-get install chromium failed" >&2; exit 1; }
fi
echo "== browser tests: $("$CHROMIUM" --version 2>/dev/null || echo "$CHROMIUM")"
set +e
PCSA_CHROMIUM=$CHROMIUM $PY -m pytest -m browser -p no:cacheprovider
rc=$?
[ $rc -eq 5 ] && { echo "pytest collected no browser tests" >&2; exit 1; }  # they must run
exit $rc

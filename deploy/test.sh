#!/usr/bin/env bash
# Set up (see setup.sh) and run the whole test suite; extra arguments go to pytest.
# The browser tests drive Debian's chromium (Playwright cannot download a browser here):
# it is installed with apt when missing, which needs root (or sudo).
set -euo pipefail
cd "$(dirname "$0")/.."
bash deploy/setup.sh
if [ ! -x /usr/bin/chromium ]; then
  SUDO=""
  if [ "$(id -u)" != 0 ] && command -v sudo >/dev/null; then SUDO="sudo"; fi
  echo "deploy/test.sh: installing chromium for the browser tests (apt-get)" >&2
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq chromium >/dev/null
fi
exec .venv/bin/python -m pytest "$@"

#!/usr/bin/env bash
# Set up (see setup.sh) and run the whole test suite; extra arguments go to pytest.
# The browser tests drive Debian's chromium (Playwright cannot download a browser here):
# it is installed with apt when missing, which needs root (or sudo), as are node and npm.
set -euo pipefail
cd "$(dirname "$0")/.."
bash deploy/setup.sh
# The Foxglove export's test reads the file with Foxglove's own TypeScript reader: node
# and npm (the test installs @mcap/core from the npm registry into .cache/).
MISSING=()
[ -x /usr/bin/chromium ] || MISSING+=(chromium)
command -v node >/dev/null || MISSING+=(nodejs)
command -v npm >/dev/null || MISSING+=(npm)
# The reference firmware's tests (tests/test_firmware.py): gcc and make build its C core
# for the host (a fresh Debian may have neither), and Debian's bare-metal toolchain its
# STM32 image. That one goes in without its recommends (newlib, the manuals): the
# firmware is freestanding and needs the compiler and binutils only.
command -v gcc >/dev/null || MISSING+=(gcc)
command -v make >/dev/null || MISSING+=(make)
BARE=()
command -v arm-none-eabi-gcc >/dev/null || BARE+=(gcc-arm-none-eabi)
if [ ${#MISSING[@]} -gt 0 ] || [ ${#BARE[@]} -gt 0 ]; then
  SUDO=""
  if [ "$(id -u)" != 0 ] && command -v sudo >/dev/null; then SUDO="sudo"; fi
  echo "deploy/test.sh: installing ${MISSING[*]} ${BARE[*]} for the browser, log-reader and firmware tests (apt-get)" >&2
  $SUDO apt-get update -qq
  if [ ${#MISSING[@]} -gt 0 ]; then
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${MISSING[@]}" >/dev/null
  fi
  if [ ${#BARE[@]} -gt 0 ]; then
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends \
      "${BARE[@]}" >/dev/null
  fi
fi
# Two parts. First every test but the real-time ones, on pytest-xdist workers, one more
# than the cores: part of each test is waiting for its processes and sockets, and with
# one worker per core the two cores here were 84 % busy (the part took 195 s; 173-177 s
# with three workers, as long with four). A test file's tests run on one worker, so its
# module fixtures stay together; each worker hands out TCP ports from a block of its
# own, tests/harness.py. The files go out longest first (tests/conftest.py), in that
# order, not xdist's by number of tests. Then the real-time tests (marker "realtime": the rig at its own rate, browsers driving it) alone, since
# what they check is the machine's timing. Exit status 5 from a part means it selected
# no test (a run of one file, say); the run fails if either part fails.
WORKERS="${PENDULAB_TEST_WORKERS:-$(( $(nproc) + 1 ))}"
status=0
.venv/bin/python -m pytest -m "not realtime" -n "$WORKERS" --dist loadfile --no-loadscope-reorder \
  "$@" || status=$?
parallel=$status
status=0
.venv/bin/python -m pytest -m realtime "$@" || status=$?
alone=$status
for part in "$parallel" "$alone"; do
  if [ "$part" != 0 ] && [ "$part" != 5 ]; then exit "$part"; fi
done
if [ "$parallel" = 5 ] && [ "$alone" = 5 ]; then exit 5; fi
exit 0

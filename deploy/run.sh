#!/usr/bin/env bash
# Set up (see setup.sh) and run the main job: `pendulab` with the given arguments
# (no arguments: the headless simulated demo).
set -euo pipefail
cd "$(dirname "$0")/.."
bash deploy/setup.sh
exec .venv/bin/pendulab "$@"

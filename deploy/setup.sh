#!/usr/bin/env bash
# Create .venv inside the repository and install pendulab (editable) with its test tools.
# Safe to run again: it reinstalls only when pyproject.toml changed since the last run.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  "$PYTHON" -m venv .venv
fi
stamp=.venv/.pendulab-installed
want="$(sha256sum pyproject.toml | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  # uv (from PyPI, into the venv) installs the same packages from the same index in
  # under half pip's time (8 s against 18 s here, bytecode compiled by both). It does not
  # read pip's configuration: where pip is set up for a mirror or a proxy and uv cannot
  # reach the index, or with PENDULAB_INSTALLER=pip, pip installs them instead.
  if [ "${PENDULAB_INSTALLER:-uv}" = uv ] \
    && .venv/bin/python -m pip install --quiet uv \
    && .venv/bin/uv pip install --quiet --python .venv/bin/python --compile-bytecode -e ".[test]"
  then
    :
  else
    .venv/bin/python -m pip install --quiet --upgrade pip
    .venv/bin/python -m pip install --quiet -e ".[test]"
  fi
  echo "$want" > "$stamp"
fi
# The project's own modules, compiled now: an editable install leaves them as sources,
# and where the environment sets PYTHONDONTWRITEBYTECODE (containers often do) every
# process would compile them again at each start (half the 0.1 s import of
# `pendulab get`, and about 0.15 s of each loop process's start on this machine).
# A module changed later is compiled in memory as usual, until the next run of this.
.venv/bin/python -m compileall -q -j 0 shared services dashboard >/dev/null

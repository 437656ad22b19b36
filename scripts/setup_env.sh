#!/usr/bin/env bash
# Create (or reuse) the project's virtual environment in .venv and install the
# pinned dependencies plus this package (editable). Safe to run repeatedly.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="${FSE_VENV:-$here/.venv}"
py="${PYTHON:-python3}"
stamp="$venv/.fse-installed"
want="$(cat "$here/requirements.txt" "$here/requirements-dev.txt" "$here/setup.py" | sha256sum | cut -c1-16)"
if [ ! -x "$venv/bin/python" ]; then
  echo "[setup] creating virtual environment in $venv" >&2
  "$py" -m venv "$venv"
fi
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "[setup] installing pinned dependencies (first run takes about a minute)" >&2
  log="$venv/pip-install.log"
  if ! { "$venv/bin/python" -m pip install --disable-pip-version-check --upgrade pip \
         && "$venv/bin/python" -m pip install --disable-pip-version-check -r "$here/requirements-dev.txt" \
         && "$venv/bin/python" -m pip install --disable-pip-version-check --no-deps -e "$here"; } >"$log" 2>&1; then
    tail -n 30 "$log" >&2
    echo "[setup] pip install failed; full log in $log" >&2
    exit 1
  fi
  echo "$want" > "$stamp"
fi

#!/usr/bin/env bash
# Run the whole test suite (ruff + pytest) from a fresh machine: sets up .venv first.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$here/scripts/setup_env.sh"
venv="${FSE_VENV:-$here/.venv}"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-57}"
export MPLBACKEND=Agg
cd "$here"
"$venv/bin/python" -m pytest "$@"

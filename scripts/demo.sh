#!/usr/bin/env bash
# Replay the shipped demo bag and write the report to ./demo_out (sets up .venv first).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$here/scripts/setup_env.sh"
venv="${FSE_VENV:-$here/.venv}"
out="${1:-$here/demo_out}"
"$venv/bin/flight-state-estimator" replay "$here/bags/demo" --out "$out" --force
echo "report: $out/report.html"

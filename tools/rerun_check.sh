#!/usr/bin/env bash
# Checks that Rerun's MCAP import shows a skyhaul recording in 3D: /tf becomes Transform3D and
# /points becomes Points3D. Needs python3 and network for the first `pip install` (pinned in
# tools/requirements-rerun.txt); Rerun's analytics are turned off before anything runs.
# Usage: tools/rerun_check.sh [path/to/skyhaul]   (default: target/release/skyhaul)
set -euo pipefail
cd "$(dirname "$0")/.."
bin="${1:-target/release/skyhaul}"
venv="${RERUN_VENV:-target/rerun-venv}"
if [ ! -x "$venv/bin/rerun" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q -r tools/requirements-rerun.txt
fi
export RERUN_ANALYTICS=0
"$venv/bin/rerun" analytics disable >/dev/null 2>&1
dir="$(mktemp -d)"
trap 'rm -rf "$dir"' EXIT
"$bin" fly --no-zenoh --episodes 1 --duration 3 --record "$dir/flight.mcap" >/dev/null 2>&1
"$venv/bin/rerun" mcap convert "$dir/flight.mcap" -o "$dir/flight.rrd" >/dev/null 2>&1
"$venv/bin/rerun" rrd print "$dir/flight.rrd" 2>/dev/null > "$dir/print.txt"
grep -q "/tf - data columns: \[Transform3D" "$dir/print.txt" || { echo "no Transform3D on /tf"; exit 1; }
grep -q "/points - data columns: .*Points3D:positions" "$dir/print.txt" || { echo "no Points3D on /points"; exit 1; }
# The safetensors model reads in Python as the README shows.
"$venv/bin/python" - <<'PY'
from safetensors import safe_open
f = safe_open("assets/models/default.safetensors", "np")
w, header = f.get_tensor("member0.layer0.weight"), f.metadata()["skyhaul"]
assert w.ndim == 2 and '"format":"skyhaul-ensemble-3"' in header, (w.shape, header[:80])
PY
echo "rerun: /tf as Transform3D, /points as Points3D; safetensors model reads in Python: ok"

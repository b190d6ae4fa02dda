#!/usr/bin/env bash
# The sweep on a local Ray cluster (loopback only) gives the same per-job hashes as the local
# backend. Not in CI (it installs Ray, ~100 MB). Run from the repository root:
#   bash tools/ray_check.sh [SPEC]        (default: a 12-job spec; sweeps/shipped_model.toml works too)
# Needs python3 with venv; Ray is installed from tools/requirements-ray.txt into .venv-ray/.
set -euo pipefail
cd "$(dirname "$0")/.."
spec=${1:-}
work=$(mktemp -d)
trap 'ray stop >/dev/null 2>&1 || true; rm -rf "$work"' EXIT

if [ ! -x .venv-ray/bin/python ]; then
  python3 -m venv .venv-ray
  .venv-ray/bin/pip install -q -r tools/requirements-ray.txt
fi
export PATH="$PWD/.venv-ray/bin:$PATH"
# Loopback only, no usage statistics, a token of our own for this cluster.
export RAY_USAGE_STATS_ENABLED=0
export RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0 # Ray's single-machine mode: every address 127.0.0.1
export RAY_AUTH_TOKEN_PATH="$work/ray_token"
python3 -c "import secrets; print(secrets.token_hex(32))" > "$RAY_AUTH_TOKEN_PATH"

cargo build --release --locked
bin=target/release/skyhaul
if [ -z "$spec" ]; then
  spec="$work/ray_check.toml"
  cat > "$spec" <<'EOF'
name = "ray-check"
seed = 9001
episodes = 3
[fixed]
duration = 10
[grid]
controller = ["pid", "mpc"]
"residual-tilt" = [0.0, 0.01]
EOF
fi

ray start --head --node-ip-address=127.0.0.1 --port=6390 --include-dashboard=false \
  --disable-usage-stats --num-cpus="$(nproc)" >/dev/null
"$bin" sweep "$spec" --out "$work/local" --workers 2
"$bin" sweep "$spec" --out "$work/ray" --ray 127.0.0.1:6390 --python "$PWD/.venv-ray/bin/python"
grep -q '"backend":"ray"' "$work/ray/results.jsonl"
"$bin" sweep verify "$work/local" "$work/ray"
"$bin" sweep verify "$work/ray"
echo "ray_check: the Ray run and the local run agree job for job"

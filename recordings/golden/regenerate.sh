#!/usr/bin/env bash
# Regenerates the golden recordings. Run it only when the physics or the controllers change on
# purpose (the replay tests then fail on the old files, naming the first differing step), and
# commit the new files with the change that explains them.
set -euo pipefail
cd "$(dirname "$0")/../.."
cargo build --release
bin=target/release/skyhaul
out=recordings/golden
for s in default single single_payload quad; do
  "$bin" fly --no-zenoh --scenario "scenarios/$s.toml" --controller pid --episodes 1 --seed 1 --duration 8 \
    --record "$out/$s-pid.mcap" --json
done
"$bin" fly --no-zenoh --scenario scenarios/default.toml --controller teleop --script assets/teleop_script.toml \
  --episodes 1 --seed 1 --duration 10 --record "$out/default-teleop-script.mcap" --json
for f in "$out"/*.mcap; do "$bin" replay "$f" --replan; done

#!/bin/bash
# The one-host topology when the node holding its endpoint dies (docs/deployment.md):
# `taco teleop` takes the endpoint first, `taco sim --operator` and `taco collect` join;
# teleop is killed 20 s in and started again 10 s later; prints the recorded episode's
# per-stream cadence (rate, worst gap, flags). Usage: scripts/hub-failover.sh [TACO_BINARY]
set -eu
taco=$(realpath "${1:-target/debug/taco}")
dir=$(mktemp -d)
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
export RUST_LOG=info TACO_ZENOH_AUTO_ENDPOINT="tcp/127.0.0.1:$port"
cd "$dir"
"$taco" teleop --calibration-dir cal --recalibrate >teleop-1.log 2>&1 & teleop=$!
sleep 2
"$taco" sim --operator --episode-s 60 60 --duration-s 50 >sim.log 2>&1 & sim=$!
"$taco" collect --root data --duration-s 50 >collect.log 2>&1 & collect=$!
sleep 20; kill "$teleop"; wait "$teleop" || true; echo "teleop killed"
sleep 10; "$taco" teleop --calibration-dir cal >teleop-2.log 2>&1 & teleop=$!; echo "teleop restarted"
wait "$sim" "$collect"; kill "$teleop" || true
python3 - <<'PY'
import glob, json
for f in sorted(glob.glob("data/play/meta/*.json")):
    s = json.load(open(f))
    print(f"{s['episode_id']}: {s['duration_s']:.1f} s")
    for topic, ch in sorted(s["cadence"]["channels"].items()):
        if ch.get("target_hz"):
            print(f"  {topic}: {ch['achieved_hz']:.1f} of {ch['target_hz']} Hz, worst gap {ch['worst_gap_ms']:.0f} ms, {ch['flags'] or 'no flags'}")
PY
echo "logs and data: $dir"

#!/usr/bin/env bash
# Live-node benchmark (docs/performance.md, "The live nodes"): the 1000 multifloor frames replayed at 15 fps, with a
# camera's jittered stamps, into place_node + sift_node started as separate processes, on loopback DDS with a random
# domain id; reports each node's CPU time per frame (from /proc/PID/stat) beside the replay's rating.
# Usage: scripts/bench_nodes.sh [OUT_DIR]   (needs ../shared; `make bench-nodes` runs it)
#   JITTER_MS (default 3): standard deviation of the stamp jitter, 0 for exact stamps; BIN (default .venv/bin).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
OUT=${1:-out/bench_nodes}
JITTER_MS=${JITTER_MS:-3}
source scripts/node_cpu.sh
bench_setup bench_nodes "$OUT"
$BIN/sift_node --ros-args -p model:="$OUT/model" > "$OUT/sift_node.log" 2>&1 & SIFT=$!
$BIN/place_node --ros-args -p model:="$OUT/model" > "$OUT/place_node.log" 2>&1 & PLACE=$!
trap 'kill -INT $PLACE $SIFT 2>/dev/null; wait' EXIT
wait_for_line "$OUT/sift_node.log" 'answering SIFT requests'
wait_for_line "$OUT/place_node.log" 'listening on'
cpu_start place_node:$PLACE sift_node:$SIFT
$BIN/place-recognition replay "$BAG" --model "$OUT/model" --json "$OUT/replay.json" --report "$OUT/report" --overwrite
cpu_report "$OUT/cpu.json" 1000 place_node:$PLACE sift_node:$SIFT

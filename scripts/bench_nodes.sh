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
LIST=${SHARED:-../shared}/data/multifloor/places.lst
[ -f "$LIST" ] || { echo "bench_nodes: $LIST not found (the benchmark replays the shared multifloor frames)" >&2; exit 2; }
mkdir -p "$OUT"
source scripts/node_cpu.sh
# the model of docs/results.md, "The multifloor frames": blocks 0,2,4,6,8 of every floor, every 5th frame
[ -d "$OUT/model" ] || $BIN/place-recognition experiment --train "$LIST" --test "$LIST" --train-blocks 0,2,4,6,8 --test-blocks 1,3,5,7,9 \
       --no-peers --save-model "$OUT/model" --quiet > "$OUT/train.log"
BAG=$OUT/bag15-jitter${JITTER_MS}ms
[ -d "$BAG" ] || $BIN/place-recognition export-bag "$LIST" "$BAG" --fps 15 --jitter-ms "$JITTER_MS" --quiet > /dev/null
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=$(( (RANDOM % 130) + 101 ))   # 101..230: the tests take 1..100
$BIN/sift_node --ros-args -p model:="$OUT/model" > "$OUT/sift_node.log" 2>&1 & SIFT=$!
$BIN/place_node --ros-args -p model:="$OUT/model" > "$OUT/place_node.log" 2>&1 & PLACE=$!
trap 'kill -INT $PLACE $SIFT 2>/dev/null; wait' EXIT
wait_for_line "$OUT/sift_node.log" 'answering SIFT requests'
wait_for_line "$OUT/place_node.log" 'listening on'
cpu_start place_node:$PLACE sift_node:$SIFT
$BIN/place-recognition replay "$BAG" --model "$OUT/model" --json "$OUT/replay.json" --report "$OUT/report" --overwrite
cpu_report "$OUT/cpu.json" 1000 place_node:$PLACE sift_node:$SIFT

#!/usr/bin/env bash
# Live-node benchmark (docs/performance.md, "The live nodes"): the 1000 multifloor frames replayed at 15 fps into
# place_node + sift_node started as separate processes, on loopback DDS with a random domain id.
# Usage: scripts/bench_nodes.sh [OUT_DIR]   (needs ../shared; `make bench-nodes` runs it)
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=.venv/bin
OUT=${1:-out/bench_nodes}
LIST=${SHARED:-../shared}/data/multifloor/places.lst
[ -f "$LIST" ] || { echo "bench_nodes: $LIST not found (the benchmark replays the shared multifloor frames)" >&2; exit 2; }
mkdir -p "$OUT"
# the model of docs/results.md, "The multifloor frames": blocks 0,2,4,6,8 of every floor, every 5th frame
[ -d "$OUT/model" ] || $BIN/place-recognition experiment --train "$LIST" --test "$LIST" --train-blocks 0,2,4,6,8 --test-blocks 1,3,5,7,9 \
       --no-peers --save-model "$OUT/model" --quiet > "$OUT/train.log"
[ -d "$OUT/bag15" ] || $BIN/place-recognition export-bag "$LIST" "$OUT/bag15" --fps 15 > /dev/null
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=$(( (RANDOM % 100) + 1 ))
$BIN/sift_node --ros-args -p model:="$OUT/model" > "$OUT/sift_node.log" 2>&1 & SIFT=$!
$BIN/place_node --ros-args -p model:="$OUT/model" > "$OUT/place_node.log" 2>&1 & PLACE=$!
trap 'kill -INT $PLACE $SIFT 2>/dev/null; wait' EXIT
$BIN/place-recognition replay "$OUT/bag15" --model "$OUT/model" --json "$OUT/replay.json" --report "$OUT/report" --overwrite

#!/usr/bin/env bash
# Two robots on one SIFT node (docs/performance.md, "The live nodes"): the bag of scripts/bench_nodes.sh (1000
# multifloor frames at 15 fps, jittered stamps) replayed at the same time into two place nodes, in namespaces
# /robot1 and /robot2, that share one sift_node (their sift_request / sift_reply remapped to its topics). Reports
# per robot the decision latency and the `sift: overloaded` / `sift: timeout` flags, and each node's CPU per frame.
# Usage: scripts/bench_two_robots.sh [OUT_DIR]   (needs ../shared; builds the model and bag as bench_nodes.sh does)
#   JITTER_MS (default 3), BIN (default .venv/bin) as in bench_nodes.sh.
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-.venv/bin}
OUT=${1:-out/bench_two_robots}
JITTER_MS=${JITTER_MS:-3}
source scripts/node_cpu.sh
bench_setup bench_two_robots "$OUT"
$BIN/sift_node --ros-args -p model:="$OUT/model" > "$OUT/sift_node.log" 2>&1 & SIFT=$!
$BIN/place_node --ros-args -r __ns:=/robot1 -r sift_request:=/sift_request -r sift_reply:=/sift_reply \
    -p model:="$OUT/model" > "$OUT/robot1_place_node.log" 2>&1 & P1=$!
$BIN/place_node --ros-args -r __ns:=/robot2 -r sift_request:=/sift_request -r sift_reply:=/sift_reply \
    -p model:="$OUT/model" > "$OUT/robot2_place_node.log" 2>&1 & P2=$!
trap 'kill -INT $P1 $P2 $SIFT 2>/dev/null; wait' EXIT
wait_for_line "$OUT/sift_node.log" 'answering SIFT requests'
wait_for_line "$OUT/robot1_place_node.log" 'listening on'
wait_for_line "$OUT/robot2_place_node.log" 'listening on'
cpu_start robot1/place_node:$P1 robot2/place_node:$P2 sift_node:$SIFT
for r in robot1 robot2; do
    $BIN/place-recognition replay "$BAG" --publish-topic /$r/image --decision-topic /$r/place_node/decision \
        --no-offline --quiet --json "$OUT/$r.json" > "$OUT/$r.replay.log" 2>&1 & eval "R_$r=\$!"
done
wait "$R_robot1" "$R_robot2"
cpu_report "$OUT/cpu.json" 1000 robot1/place_node:$P1 robot2/place_node:$P2 sift_node:$SIFT
$BIN/python - "$OUT" <<'PY'
import json, sys
out = sys.argv[1]
for r in ('robot1', 'robot2'):
    d = json.load(open(f'{out}/{r}.json'))
    flags, lat, sift = d['flags'], d['latency_ms'], d['latency_ms_sift_decisions']
    print(f"{r}: {d['decided']} of {d['frames']} decided, SIFT asked for {100 * d['sift_fraction']:.1f} %, "
          f"sift: overloaded x{flags.get('sift: overloaded', 0)}, sift: timeout x{flags.get('sift: timeout', 0)}; "
          f"decision p50 / p95 {lat['p50']:.1f} / {lat['p95']:.1f} ms, with SIFT {sift['p50']:.1f} / {sift['p95']:.1f} ms")
PY

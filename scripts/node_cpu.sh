# CPU time of node processes from /proc/PID/stat (utime + stime), for scripts/bench_nodes.sh and
# scripts/bench_two_robots.sh (docs/performance.md, "The live nodes"). Source it; Linux only.
#   wait_for_line LOG TEXT          wait (up to 120 s) until a node's log shows TEXT (the node is up)
#   cpu_start NAME:PID ...          idle CPU over 5 s, then the counters at the start of the replay
#   cpu_report JSON FRAMES NAME:PID ...   CPU per frame since cpu_start: printed and written to JSON
#   bench_setup NAME OUT            the benchmarks' model and bag in OUT (built once, kept), BAG set, DDS kept
#                                   on this machine in a domain the tests never take
CLK_TCK=$(getconf CLK_TCK)

wait_for_line() {
    local i
    for i in $(seq 1200); do grep -q "$2" "$1" 2>/dev/null && return 0; sleep 0.1; done
    echo "node_cpu: '$2' not in $1 after 120 s" >&2; return 1
}

cpu_ticks() {   # utime + stime of a process, in clock ticks (the fields after the command name in parentheses)
    local line rest
    read -r line < "/proc/$1/stat"
    rest=${line##*) }
    set -- $rest
    echo $(( ${12} + ${13} ))
}

now_ns() { date +%s%N; }

declare -gA CPU_T0 CPU_IDLE
cpu_start() {
    local spec t0 w0 ticks
    declare -A idle0
    w0=$(now_ns)
    for spec in "$@"; do idle0[$spec]=$(cpu_ticks "${spec#*:}"); done
    sleep 5
    for spec in "$@"; do
        ticks=$(( $(cpu_ticks "${spec#*:}") - ${idle0[$spec]} ))
        CPU_IDLE[$spec]=$(awk -v t="$ticks" -v hz="$CLK_TCK" -v ns="$(( $(now_ns) - w0 ))" \
                          'BEGIN { printf "%.2f", 100 * t / hz / (ns / 1e9) }')
        CPU_T0[$spec]=$(cpu_ticks "${spec#*:}")
    done
    CPU_W0=$(now_ns)
}

cpu_report() {
    local json=$1 frames=$2 spec name ticks wall first=1
    shift 2
    wall=$(awk -v ns="$(( $(now_ns) - CPU_W0 ))" 'BEGIN { printf "%.1f", ns / 1e9 }')
    echo "CPU of the node processes over the replay ($frames frames, ${wall} s from replay start to end):"
    printf '{"frames": %d, "wall_sec": %s, "nodes": {' "$frames" "$wall" > "$json"
    for spec in "$@"; do
        name=${spec%%:*}
        ticks=$(( $(cpu_ticks "${spec#*:}") - ${CPU_T0[$spec]} ))
        awk -v n="$name" -v t="$ticks" -v hz="$CLK_TCK" -v f="$frames" -v idle="${CPU_IDLE[$spec]}" 'BEGIN {
            ms = 1000 * t / hz / f
            printf "  %-22s %7.1f s CPU, %6.2f ms per frame = %5.1f %% of one core at 15 fps (idle before: %s %%)\n",
                   n, t / hz, ms, ms * 15 / 10, idle }'
        [ $first = 1 ] || printf ', ' >> "$json"
        first=0
        awk -v n="$name" -v t="$ticks" -v hz="$CLK_TCK" -v f="$frames" -v idle="${CPU_IDLE[$spec]}" 'BEGIN {
            ms = 1000 * t / hz / f
            printf "\"%s\": {\"cpu_sec\": %.2f, \"cpu_ms_per_frame\": %.3f, \"core_percent_at_15_fps\": %.2f, \"idle_core_percent\": %s}",
                   n, t / hz, ms, ms * 1.5, idle }' >> "$json"
    done
    echo '}}' >> "$json"
    echo "wrote $json"
}

bench_setup() {   # NAME OUT: the model of docs/results.md, "The multifloor frames" (blocks 0,2,4,6,8 of every floor,
                  # every 5th frame) and the 1000 frames as a 15 fps bag with JITTER_MS of stamp jitter
    local name=$1 out=$2 list=${SHARED:-../shared}/data/multifloor/places.lst
    [ -f "$list" ] || { echo "$name: $list not found (the benchmark replays the shared multifloor frames)" >&2; exit 2; }
    mkdir -p "$out"
    [ -d "$out/model" ] || $BIN/place-recognition experiment --train "$list" --test "$list" --train-blocks 0,2,4,6,8 \
        --test-blocks 1,3,5,7,9 --no-peers --save-model "$out/model" --quiet > "$out/train.log"
    BAG=$out/bag15-jitter${JITTER_MS}ms
    [ -d "$BAG" ] || $BIN/place-recognition export-bag "$list" "$BAG" --fps 15 --jitter-ms "$JITTER_MS" --quiet > /dev/null
    export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST ROS_DOMAIN_ID=$(( (RANDOM % 130) + 101 ))   # 101..230: tests take 1..100
}

#!/usr/bin/env bash
# Instruction counts (callgrind's Ir) of one step of each node, per scenario:
#
#   scripts/callgrind.sh [SCENARIO ...]      # default: paper third_order chain6 chain10
#
# Builds sim/examples/step_cost.rs (the release build with debug info: profile `profiling`), then runs it under `valgrind --tool=callgrind` once per
# scenario and node, counting only its `measured_*` functions (`--toggle-collect`): REPS steps,
# each from the same state (a time-triggered closed loop after 1000 steps). Prints the mean
# instructions per step, total / REPS. The counts are exact and repeat from run to run on one
# machine with one toolchain; another CPU (libm picks its tanh by CPU features), glibc or rustc
# gives other counts. The callgrind files are left in target/callgrind/ for callgrind_annotate.
set -euo pipefail

cd "$(dirname "$0")/.."
REPS=${REPS:-1000}
NODES=(plant sensor act-event act-hold loop)
SCENARIOS=("$@")
[ ${#SCENARIOS[@]} -gt 0 ] || SCENARIOS=(paper third_order chain6 chain10)

cargo build --profile profiling --quiet -p sim --example step_cost
bin=target/profiling/examples/step_cost
out=target/callgrind
mkdir -p "$out"

echo "instructions per step (callgrind Ir, mean of $REPS steps; $(valgrind --version), $(rustc --version | cut -d' ' -f1-2))"
printf '%-12s' scenario
printf ' %12s' "${NODES[@]}"
echo
for s in "${SCENARIOS[@]}"; do
    printf '%-12s' "$s"
    for node in "${NODES[@]}"; do
        file="$out/$s.$node.out"
        valgrind --tool=callgrind --toggle-collect='step_cost::measured_*' \
            --callgrind-out-file="$file" "$bin" "$s" "$node" "$REPS" 2>/dev/null
        total=$(sed -n 's/^summary: //p' "$file")
        printf ' %12s' "$(awk -v t="$total" -v r="$REPS" 'BEGIN { printf "%.1f", t / r }')"
    done
    echo
done

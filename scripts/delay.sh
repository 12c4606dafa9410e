#!/bin/sh
# Every measured number and figure of docs/DELAY.md (and NETWORK.md's delay tables): the delay
# sweeps on each link, 0 to 5 steps, alone and mixed with loss (in-process sim), and the rows of
# one to three steps of output delay again as three processes per run, into $OUT (default
# target/delay), the figures copied into docs/figures/delay/. Checks that the three-process rows
# are the sim's.
# Usage: sh scripts/delay.sh   (from the repository root; E=path/to/etcnet to use another build)
set -eu
OUT=${OUT:-target/delay}
if [ -z "${E:-}" ]; then
    cargo build --release --quiet
    E=target/release/etcnet
fi
mkdir -p "$OUT" docs/figures/delay
LOSS="--set link.event.loss=0.1 --set link.control.loss=0.1 --set link.output.loss=0.05"
for L in event control output; do
    $E link-sweep --axis link.$L.delay=0,1,2,3,4,5 --out "$OUT" --name $L-delay > "$OUT/$L-delay.md"
    # shellcheck disable=SC2086
    $E link-sweep --axis link.$L.delay=0,1,2,3,4,5 $LOSS --seeds 3 --out "$OUT" --name $L-delay-loss > "$OUT/$L-delay-loss.md"
done
$E link-sweep --axis link.output.delay=1,2,3 --scheme paper_kmax --scheme paper_watch --processes \
    --out "$OUT" --name output-delay-processes > "$OUT/output-delay-processes.md"
# The three-process rows are the sim's, bit for bit.
grep -E '^(paper_kmax|paper_watch),(1|2|3),' "$OUT/output-delay.csv" | sort > "$OUT/sim-rows.csv"
tail -n +2 "$OUT/output-delay-processes.csv" | sort > "$OUT/process-rows.csv"
cmp "$OUT/sim-rows.csv" "$OUT/process-rows.csv"
echo "three-process rows = sim rows"
cp "$OUT"/*-delay.png "$OUT"/*-delay-loss.png docs/figures/delay/

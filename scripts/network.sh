#!/bin/sh
# Every measured number and figure of docs/NETWORK.md: the link sweeps (in-process sim) and the
# 10 % and 30 % loss rows again as three processes per run, into $OUT (default target/network),
# the figures copied into docs/figures/network/. Checks that the three-process rows are the sim's.
# Usage: sh scripts/network.sh   (from the repository root; E=path/to/etcnet to use another build)
set -eu
OUT=${OUT:-target/network}
if [ -z "${E:-}" ]; then
    cargo build --release --quiet
    E=target/release/etcnet
fi
mkdir -p "$OUT" docs/figures/network
LOSS=0,0.05,0.1,0.15,0.2,0.25,0.3,0.35,0.4,0.45,0.5
$E link-sweep --axis link.event.loss=$LOSS --seeds 5 --out "$OUT" --name event-loss > "$OUT/event-loss.md"
# The event-delay sweep of NETWORK.md is of the build before link.bound (commit 20dfec2); the
# delay sweeps since are scripts/delay.sh's.
$E link-sweep --axis link.event.loss=0.1,0.3 --seeds 5 --processes --out "$OUT" --name event-loss-processes > "$OUT/event-loss-processes.md"
# Bursts: 10 steps long on average (p_bg = 0.1), everything lost in them; p_gb / (p_gb + p_bg) of
# the steps are bad: mean losses 0, 0.1, 0.2, 0.3, 0.4, 0.5 for these p_gb, as the loss axis above.
$E link-sweep --axis link.event.burst.p_gb=0,0.011111,0.025,0.042857,0.066667,0.1 --set link.event.burst.p_bg=0.1 --set link.event.burst.loss=1 \
    --seeds 5 --out "$OUT" --name event-burst > "$OUT/event-burst.md"
$E link-sweep --axis link.control.loss=0,0.1,0.2,0.3,0.4,0.5 --seeds 5 --out "$OUT" --name control-loss > "$OUT/control-loss.md"
# The acknowledgement where the test on Delta fires the events (paper_kmax, paper with kmax = 10).
$E link-sweep --axis link.event.loss=0,0.3,0.5 --seeds 5 --scheme paper_kmax --scheme "paper_kmax + ack=paper_kmax,trigger.ack=true" \
    --scheme "paper + kmax 10=paper,trigger.kmax=10" --scheme "paper + kmax 10 + ack=paper,trigger.kmax=10,trigger.ack=true" \
    --out "$OUT" --name event-loss-ack > "$OUT/event-loss-ack.md"
# The three-process rows are the sim's, bit for bit.
grep -E ',(0\.1|0\.3),' "$OUT/event-loss.csv" | sort > "$OUT/sim-rows.csv"
tail -n +2 "$OUT/event-loss-processes.csv" | sort > "$OUT/process-rows.csv"
cmp "$OUT/sim-rows.csv" "$OUT/process-rows.csv"
echo "three-process rows = sim rows"
cp "$OUT"/*.png docs/figures/network/

#!/bin/sh
# Every sweep, summary and figure of docs/TRIGGERS.md ("Beating Table 1 under the networked
# pattern"), from scratch.
# CSVs and plots go to docs/figures/triggers/<sweep>/, summaries and traces to $OUT.
# Usage: sh scripts/reproduce-triggers.sh   (from the repository root)
set -eu
OUT=${OUT:-target/triggers}
D=docs/figures/triggers
cargo build --release --quiet
E=target/release/etcnet
mkdir -p "$OUT"

# The learning that every sweep below shares, unless it sweeps it: N = 20, a 4-neuron action NN,
# gamma_a = 0.7 (what paper_watch uses).
L="--set critic.horizon=20 --set action.neurons=4 --set action.gamma_a=0.7"

# 1. The winner's family: (67) with a = 0.1 plus the tracking-error watch, and the watch alone.
$E sweep --scenario paper --pattern networked $L --set trigger.a=0.1 \
    --grid 'trigger.track.level=0.01,0.02,0.03,0.04,0.05,0.06,0.08' --grid 'trigger.delta_test=true,false' \
    --mark paper_watch --out $D/watch
# 2. Without the watch: (67) and the heartbeat, with the same learning.
$E sweep --scenario paper --pattern networked $L \
    --grid 'trigger.kmax=2,3,5,7,10' --grid 'trigger.gamma=0,2.85' --grid 'trigger.a=0.0022,0.01' \
    --mark paper_watch --out $D/heartbeat
# 3. Without the watch: the dynamic form of (67) and the heartbeat, Gamma = 0.
$E sweep --scenario paper --pattern networked $L --set trigger.gamma=0 \
    --grid 'trigger.dynamic={lambda=0.5},{lambda=0.9},{lambda=0.9,theta=2}' --grid 'trigger.kmax=3,5,7' --grid 'trigger.a=0.0022,0.01' \
    --mark paper_watch --out $D/dynamic
# 4. The learning, with the winner's trigger fixed.
$E sweep --scenario paper --pattern networked --set trigger.a=0.1 --set trigger.track.level=0.04 \
    --grid 'action.neurons=4,10' --grid 'action.gamma_a=0.28,0.4,0.55,0.7,0.85,1' --grid 'critic.horizon=10,20' \
    --mark paper_watch --out $D/learning
# 5. The paper's learning (N = 10, 10 action neurons, gamma_a = 0.28) under the new triggers.
$E sweep --scenario paper --pattern networked \
    --grid 'trigger.track=none,{level=0.01},{level=0.02},{level=0.03},{level=0.05}' --grid 'trigger.kmax=2,3,5' \
    --mark paper_watch --out $D/paper_learning
# 6. Minimum inter-event time, on the winner: removes events where they are needed.
$E sweep --scenario paper_watch --pattern networked --grid 'trigger.min_interval=1,2,3' --grid 'trigger.kmax=none,5' \
    --mark paper_watch --out $D/min_interval

# The winner, both patterns, and its Figures 2-9 against paper_kmax (the paper's trigger with kmax = 3).
for P in networked centralized; do
    $E sim --scenario paper_watch --pattern $P --summary "$D/paper_watch-$P.json" --trace "$OUT/paper_watch-$P.csv"
done
$E sim --scenario paper_kmax --pattern networked --trace "$OUT/paper_kmax-networked.csv" --summary "$OUT/paper_kmax-networked.json"
$E plot "$OUT/paper_watch-networked.csv" --compare "$OUT/paper_kmax-networked.csv" \
    --labels "paper_watch,paper_kmax" --out "$OUT/fig-paper_watch"
mkdir -p $D/paper_watch-networked
cp "$OUT"/fig-paper_watch/*.png $D/paper_watch-networked/
echo "done: $D, $OUT"

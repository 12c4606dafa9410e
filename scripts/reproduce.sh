#!/bin/sh
# Every measured number and figure of docs/REPORT.md, from scratch: traces, summaries, sweeps
# into $OUT (default target/report), the PNGs copied into docs/figures/.
# Usage: sh scripts/reproduce.sh   (from the repository root)
set -eu
OUT=${OUT:-target/report}
cargo build --release --quiet
E=target/release/etcnet
mkdir -p "$OUT" docs/figures
for P in centralized networked; do
    $E sim --scenario paper --pattern $P --trace "$OUT/paper-$P.csv" --summary "$OUT/paper-$P.json"
    $E sim --scenario paper --pattern $P --set critic.enabled=false --trace "$OUT/standin-$P.csv" --summary "$OUT/standin-$P.json"
    $E sim --scenario paper --pattern $P --set trigger.kmax=3 --trace "$OUT/kmax3-$P.csv" --summary "$OUT/kmax3-$P.json"
    $E sim --scenario paper --pattern $P --set trigger.kmax=3 --set critic.enabled=false --trace "$OUT/kmax3-standin-$P.csv" --summary "$OUT/kmax3-standin-$P.json"
    $E sim --scenario paper --pattern $P --set trigger.gamma=0 --summary "$OUT/gamma0-$P.json"
done
# Other readings (REPORT.md, "Other readings of (67) and of MSTE"): Gamma z1^2 in the denominator;
# half_mste is in every summary.
for P in centralized networked; do
    for C in true false; do
        $E sim --scenario paper --pattern $P --set trigger.gamma_term=denominator --set critic.enabled=$C --summary "$OUT/denominator-critic$C-$P.json"
    done
done
for K in 5 10; do
    $E sim --scenario paper --pattern networked --set trigger.gamma_term=denominator --set trigger.kmax=$K --summary "$OUT/denominator-kmax$K-networked.json"
done
for N in 5 20; do
    $E sim --scenario paper --pattern centralized --set trigger.gamma_term=denominator --set critic.horizon=$N --summary "$OUT/denominator-horizon$N-centralized.json"
done
for P in centralized networked; do
    $E sim --scenario paper --pattern $P --set trigger.gamma_term=denominator --trace "$OUT/denominator-$P.csv" --summary "$OUT/denominator-$P.json"
    python3 scripts/trigger_margin.py "$OUT/denominator-$P.csv" --gamma-term denominator > "$OUT/margin-denominator-$P.txt"
done
$E sweep --scenario paper --pattern networked \
    --grid 'trigger.gamma=0,0.01,0.1,0.5,1,2.85' --grid 'trigger.kmax=2,3,4,5,6,8,10,15,20,none' --out "$OUT/sweep-networked"
$E sweep --scenario paper --pattern centralized \
    --grid 'trigger.gamma=0,0.01,0.1,0.5,1,2.85' --grid 'trigger.kmax=2,3,4,5,6,8,10,15,20,none' --out "$OUT/sweep-centralized"
$E sweep --scenario paper --pattern networked \
    --grid 'trigger.gamma=0,0.1,0.5,2.85' --grid 'trigger.kmax=2,3,5,10,none' --grid 'trigger.a=0.0002,0.0022,0.01' --out "$OUT/sweep-networked-a"
python3 scripts/trigger_margin.py "$OUT/paper-centralized.csv" > "$OUT/margin-centralized.txt"
python3 scripts/trigger_margin.py "$OUT/paper-networked.csv" > "$OUT/margin-networked.txt"

L="this scheme,stand-in for [44] (critic off, J = 0)"
$E plot "$OUT/paper-centralized.csv" --compare "$OUT/standin-centralized.csv" --labels "$L" --out "$OUT/fig-paper-centralized"
$E plot "$OUT/kmax3-networked.csv" --compare "$OUT/kmax3-standin-networked.csv" --labels "$L" --out "$OUT/fig-kmax3-networked"
rm -rf docs/figures/paper-centralized docs/figures/kmax3-networked docs/figures/sweep-networked docs/figures/sweep-centralized
mkdir -p docs/figures/paper-centralized docs/figures/kmax3-networked docs/figures/sweep-networked docs/figures/sweep-centralized
cp "$OUT"/fig-paper-centralized/*.png docs/figures/paper-centralized/
cp "$OUT"/fig-kmax3-networked/*.png docs/figures/kmax3-networked/
cp "$OUT"/sweep-networked/pareto.png docs/figures/sweep-networked/
cp "$OUT"/sweep-centralized/pareto.png docs/figures/sweep-centralized/
echo "done: $OUT, docs/figures"

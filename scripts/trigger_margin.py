#!/usr/bin/env python3
"""Why the paper's trigger (67) starves, measured on a trace of `etcnet sim --trace`.

usage: python3 scripts/trigger_margin.py TRACE.csv [--gamma 2.85 --a 0.0022 --b 1 --c 1.5 --n 2]
                                                  [--gamma-term numerator|denominator]

Reads a trace of the centralized pattern (there w(k) = |Wa(k)|^2, the trace's `wa` squared; in
the networked pattern it is the same while Wa does not change) and prints: how far the signals
move, the threshold (Gamma z1^2 + a) / (b w + c) of (67) (or, with --gamma-term denominator,
a / (b w + c + Gamma z1^2)) against |xhat(k) - xhat(k_s)|^2, where the events fall, which weights
change at which steps, and the MSTE, (1/K) sum z1^2, and half of it, of the run and of its second
half. Standard library only.
"""
import argparse
import csv
import statistics


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("trace")
    ap.add_argument("--gamma", type=float, default=2.85)
    ap.add_argument("--a", type=float, default=0.0022)
    ap.add_argument("--b", type=float, default=1.0)
    ap.add_argument("--c", type=float, default=1.5)
    ap.add_argument("--n", type=int, default=2)
    ap.add_argument("--gamma-term", choices=["numerator", "denominator"], default="numerator")
    o = ap.parse_args()
    rows = list(csv.DictReader(open(o.trace)))
    n = o.n
    f = lambda r, k: float(r[k])
    K = len(rows)
    ev = [r["event"] == "1" for r in rows]
    u = [f(r, "u") for r in rows]
    y = [f(r, "y") for r in rows]
    yd = [f(r, "yd") for r in rows]
    z1 = [f(r, "z1") for r in rows]
    xh = [[f(r, f"xhat{i}") for i in range(1, n + 1)] for r in rows]
    wa = [f(r, "wa") for r in rows]
    wc = [f(r, "wc") for r in rows]
    th = [[f(r, f"theta{i}") for i in range(1, n + 1)] for r in rows]

    print(f"steps {K}, events {sum(ev)} ({100 * sum(ev) / K:.1f} %)")
    mste = sum(v * v for v in z1) / K
    late = z1[K // 2:]
    late_mste = sum(v * v for v in late) / len(late)
    print(f"MSTE {mste:.6f} (half: {mste / 2:.6f}); over k >= {K // 2}: {late_mste:.6f} "
          f"(half: {late_mste / 2:.6f}), {sum(ev[K // 2:])} events")
    print(f"max |u| = {max(map(abs, u)):.4f}; max |y| = {max(map(abs, y)):.4f}; "
          f"yd in [{min(yd):.3f}, {max(yd):.3f}]; max |xhat_i| = "
          + ", ".join(f"{max(abs(v[i]) for v in xh):.4f}" for i in range(n)))

    # Delta(k) against the estimate sent at the last event before k; threshold of (67).
    ks = None
    margin = []  # (k, |Delta|^2, threshold, event)
    for k in range(K):
        if o.gamma_term == "numerator":
            thr = (o.gamma * z1[k] ** 2 + o.a) / (o.b * wa[k] ** 2 + o.c)
        else:
            thr = o.a / (o.b * wa[k] ** 2 + o.c + o.gamma * z1[k] ** 2)
        if ks is None:
            d2 = float("nan")
        else:
            d2 = sum((xh[k][i] - xh[ks][i]) ** 2 for i in range(n))
        margin.append((k, d2, thr, ev[k]))
        if ev[k]:
            ks = k
    later = [m for m in margin if m[0] > 0]
    quiet = [m for m in later if not m[3]]
    fired = [m for m in later if m[3]]
    thr_all = [m[2] for m in later]
    print(f"threshold over k > 0: min {min(thr_all):.5f}, median {statistics.median(thr_all):.4f}, "
          f"max {max(thr_all):.4f} (a/(b w + c) floor ~ {o.a / (o.b * wa[0] ** 2 + o.c):.5f})")
    print(f"|Delta|^2 over k > 0: median {statistics.median(m[1] for m in later):.2e}, max {max(m[1] for m in later):.2e}")
    print(f"steps without an event: |Delta|^2 / threshold at most {max(m[1] / m[2] for m in quiet):.3f}; "
          f"median {statistics.median(m[1] / m[2] for m in quiet):.2e}")
    if fired:
        print(f"events after k = 0: {len(fired)}; |z1| there: max {max(abs(z1[m[0]]) for m in fired):.4f} "
              f"(|z1| over the run: median {statistics.median(map(abs, z1)):.3f})")
        print("  at k = " + ", ".join(str(m[0]) for m in fired))
    # |Delta|^2 needed vs possible: the threshold where |z1| > 0.5
    big = [m for m in later if abs(z1[m[0]]) > 0.5]
    if big:
        print(f"steps with |z1| > 0.5: {len(big)}; threshold there >= {min(m[2] for m in big):.3g}, "
              f"i.e. xhat would have to move by >= {min(m[2] for m in big) ** 0.5:.3f}")

    # Which weights learn when. Wc changes only at events; Wa(k) differs from Wa(k-n) only when
    # its update was due (centralized: an event at k-n); Theta learns at every step.
    wc_changes = [k for k in range(1, K) if wc[k] != wc[k - 1]]
    wa_changes = [k for k in range(n, K) if wa[k] != wa[k - n]]
    th_changes = sum(1 for k in range(1, K) if th[k] != th[k - 1])
    ev_k = {k for k in range(K) if ev[k]}
    print(f"steps where |Wc| changes: {len(wc_changes)}, all at events: {all(k in ev_k for k in wc_changes)}")
    print(f"steps where |Wa(k)| != |Wa(k-n)|: {len(wa_changes)}, all n steps after an event: "
          f"{all(k - n in ev_k for k in wa_changes)}")
    print(f"steps where the observer weights change: {th_changes} of {K - 1}")
    # u between events: how much it moves while nothing is learned
    spans = []
    for k in range(K):
        if ev[k]:
            spans.append([k])
        elif spans:
            spans[-1].append(k)
    longest = max(spans, key=len)
    seg = [u[k] for k in longest]
    print(f"longest stretch without an event: k = {longest[0]}..{longest[-1]} ({len(longest)} steps); "
          f"u there in [{min(seg):.4f}, {max(seg):.4f}]")


if __name__ == "__main__":
    main()

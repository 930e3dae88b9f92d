#!/usr/bin/env python3
"""Holm's correction over the counted rows of several reports' paired.csv
(the whole grid's table: the n = 4 row of six tasks and the cartpole and
walker cells at n = 3, 5, 6), from each row's Wilcoxon p; prints the rows
with the p corrected over all of them.

    python3 docs/results/kl/holm.py docs/results/kl/n4/paired.csv docs/results/kl/grid-n356/paired.csv
"""
import csv
import sys


def main(paths):
    rows = []
    for path in paths:
        with open(path) as f:
            rows += [r for r in csv.DictReader(f) if r["counted"] == "1" and r["wilcoxon_p"]]
    m = len(rows)
    order = sorted(range(m), key=lambda i: float(rows[i]["wilcoxon_p"]))
    holm, running = [0.0] * m, 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * float(rows[i]["wilcoxon_p"])))
        holm[i] = running
    out = csv.writer(sys.stdout)
    out.writerow(["task", "n", "pairs", "rbrl_mean", "kl_mean", "diff_mean", "diff_ci_low",
                  "diff_ci_high", "diff_pct", "paper_improvement_pct", "wilcoxon_p",
                  f"holm_p_{m}_cells"])
    for r, h in sorted(zip(rows, holm), key=lambda x: (x[0]["task"], int(x[0]["n"]))):
        out.writerow([r["task"], r["n"], r["pairs"]] +
                     [f"{float(r[k]):.1f}" for k in ("rbrl_mean", "kl_mean", "diff_mean",
                                                      "diff_ci_low", "diff_ci_high", "diff_pct")] +
                     [r["paper_improvement_pct"], f"{float(r['wilcoxon_p']):.4f}", f"{h:.4f}"])


if __name__ == "__main__":
    main(sys.argv[1:])

#!/usr/bin/env python3
"""One ablation's runs against the same seeds' RbRL-KL (push, hinge) and
RbRL of configs/kl/paired.toml (docs/results/kl/paired/runs.csv): per seed
the metric fixed in advance (mean of the last 5 evaluations, `last5_mean`),
then per task the paired difference variant − push and variant − RbRL with
a percentile bootstrap interval (10,000 resamples of the pairs, seed 0) and
the exact two-sided Wilcoxon signed-rank p (every sign pattern; with 5
pairs the smallest possible p is 0.0625).

    python3 docs/results/kl/ablation.py tanh docs/results/kl/ablation-tanh/runs.csv \\
        > docs/results/kl/ablation-tanh/paired.csv

Prints the per-seed table (the other ablations' runs.csv layout) to
stdout and the per-task summary to stderr.
"""
import csv
import itertools
import random
import sys


def wilcoxon_exact(d):
    """Two-sided exact p of the signed-rank statistic (zeros dropped, ties
    given their mean rank)."""
    d = [x for x in d if x != 0]
    n = len(d)
    if n == 0:
        return 1.0
    order = sorted(range(n), key=lambda i: abs(d[i]))
    ranks = [0.0] * n
    i = 0
    while i < n:
        j = i
        while j + 1 < n and abs(d[order[j + 1]]) == abs(d[order[i]]):
            j += 1
        for k in range(i, j + 1):
            ranks[order[k]] = (i + j) / 2 + 1
        i = j + 1
    w_plus = sum(r for r, x in zip(ranks, d) if x > 0)
    total = sum(ranks)
    centre = total / 2
    obs = abs(w_plus - centre)
    hits = 0
    for signs in itertools.product([0, 1], repeat=n):
        w = sum(r for r, s in zip(ranks, signs) if s)
        if abs(w - centre) >= obs - 1e-9:
            hits += 1
    return hits / 2 ** n


def bootstrap_ci(d, resamples=10_000, seed=0):
    r = random.Random(seed)
    means = sorted(sum(r.choice(d) for _ in d) / len(d) for _ in range(resamples))
    return means[int(0.025 * resamples)], means[int(0.975 * resamples) - 1]


def main(name, variant_csv, paired_csv="docs/results/kl/paired/runs.csv"):
    ref = {}
    with open(paired_csv) as f:
        for r in csv.DictReader(f):
            ref[(r["task"], int(r["seed"]), r["algorithm"])] = float(r["last5_mean"])
    rows = []
    with open(variant_csv) as f:
        for r in csv.DictReader(f):
            key = (r["task"], int(r["seed"]))
            rows.append((key[0], key[1], ref[key + ("rbrl",)], ref[key + ("rbrl-kl",)],
                         float(r["last5_mean"]), float(r["kl_active_mean"])))
    out = csv.writer(sys.stdout)
    out.writerow(["ablation", "task", "seed", "rbrl", "rbrl_kl_push", "variant",
                  "variant_minus_push", "kl_active_mean"])
    for task, seed, rbrl, push, var, active in sorted(rows):
        out.writerow([name, task, seed, f"{rbrl:.1f}", f"{push:.1f}", f"{var:.1f}",
                      f"{var - push:+.1f}", f"{active:.3f}"])
    for task in sorted({r[0] for r in rows}):
        sel = [r for r in rows if r[0] == task]
        mean = lambda xs: sum(xs) / len(xs)
        line = [f"{task}: {len(sel)} seeds; RbRL {mean([r[2] for r in sel]):.1f}, "
                f"push {mean([r[3] for r in sel]):.1f}, {name} {mean([r[4] for r in sel]):.1f}, "
                f"kl_active {mean([r[5] for r in sel]):.2f}"]
        for label, col in (("push", 3), ("RbRL", 2)):
            d = [r[4] - r[col] for r in sel]
            lo, hi = bootstrap_ci(d)
            lower = sum(x < 0 for x in d)
            line.append(f"  {name} − {label}: {mean(d):+.1f} [{lo:+.1f}, {hi:+.1f}], "
                        f"Wilcoxon p {wilcoxon_exact(d):.3f}, lower in {lower} of {len(d)}")
        print("\n".join(line), file=sys.stderr)


if __name__ == "__main__":
    main(*sys.argv[1:])

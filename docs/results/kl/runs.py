#!/usr/bin/env python3
"""Every run of a sweep directory as one CSV row: task, seed, algorithm, the
final return (the last evaluation), the metric fixed in advance for the
paired comparison (the mean of the last 5 evaluations), RbRL-KL's
`kl_active` averaged over the iterations once a class is rated (as
tuning.py has it), and the number of rating classes n (a column added in
session 14: the earlier runs.csv files, all n = 4, have none).

    python3 docs/results/kl/runs.py runs/kl/grid-n4 > docs/results/kl/grid-n4/runs.csv
"""
import csv
import glob
import math
import os
import sys
import tomllib


def main(root):
    out = csv.writer(sys.stdout)
    out.writerow(["task", "seed", "algorithm", "final_return", "last5_mean", "kl_active_mean",
                  "classes"])
    rows = []
    for run in sorted(glob.glob(os.path.join(root, "runs", "*"))):
        if not os.path.exists(os.path.join(run, "eval.csv")):
            continue
        with open(os.path.join(run, "config.toml"), "rb") as f:
            cfg = tomllib.load(f)
        with open(os.path.join(run, "eval.csv")) as f:
            evals = [float(r["return_mean"]) for r in csv.DictReader(f)]
        active = []
        with open(os.path.join(run, "metrics.csv")) as f:
            for r in csv.DictReader(f):
                ks = [float(v) for k, v in r.items() if k.startswith("kl_class_") and v not in ("", None)]
                if any(not math.isnan(k) for k in ks):
                    active.append(float(r["kl_active"]))
        rows.append([cfg["run"]["task"], cfg["run"]["seed"], cfg["run"]["algorithm"],
                     f"{evals[-1]:.1f}", f"{sum(evals[-5:]) / len(evals[-5:]):.1f}",
                     f"{sum(active) / len(active):.3f}" if active else "",
                     cfg["rating"]["classes"]])
    for r in sorted(rows, key=lambda r: (r[0], r[6], r[1], r[2])):
        out.writerow(r)


if __name__ == "__main__":
    main(sys.argv[1])

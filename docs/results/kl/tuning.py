#!/usr/bin/env python3
"""What the KL tuning runs show (issue 25, item 1): per run, the mean of
`kl_active` over the iterations once a class is rated, the per-class KL in
nats per dimension of the (observation, action) rows, and, from those logged
KLs, the share of (iteration, class) pairs that a hinge at other targets
would leave active (a counterfactual on the same trajectory: the push is
small at kl.coef = 0.01, so the trajectory is taken as given).

    python3 docs/results/kl/tuning.py runs/kl/tuning > docs/results/kl/tuning.csv
"""
import csv
import glob
import math
import os
import statistics
import sys
import tomllib

DIMS = {  # observation + action dimension of each task (mlrl tasks)
    "cartpole-balance": 5 + 1,
    "ball_in_cup-catch": 8 + 2,
    "finger-spin": 9 + 2,
    "cheetah-run": 17 + 6,
    "walker-walk": 24 + 6,
    "quadruped-walk": 78 + 12,
}
GRID = [0.1, 0.2, 0.3, 0.5, 0.75, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0]


def main(root):
    out = csv.writer(sys.stdout)
    out.writerow(["task", "target_per_dim", "seed", "final_eval", "kl_active_mean",
                  "kl_per_dim_median", "kl_per_dim_q25", "kl_per_dim_q75", "rows"]
                 + [f"active_at_{t}" for t in GRID])
    for run in sorted(glob.glob(os.path.join(root, "runs", "*"))):
        with open(os.path.join(run, "config.toml"), "rb") as f:
            cfg = tomllib.load(f)
        task = cfg["run"]["task"]
        dim = DIMS[task]
        target = cfg["kl"]["target"]
        if cfg["kl"].get("target_unit", "nats") == "nats":
            target /= dim
        if not os.path.exists(os.path.join(run, "metrics.csv")):
            continue  # not started
        with open(os.path.join(run, "metrics.csv")) as f:
            rows = list(csv.DictReader(f))
        active, kls = [], []
        for r in rows:
            ks = [float(v) for k, v in r.items() if k.startswith("kl_class_") and v not in ("", None)]
            ks = [k for k in ks if not math.isnan(k)]
            if not ks:
                continue
            active.append(float(r["kl_active"]))
            kls.extend(k / dim for k in ks)
        evals = [float(r["eval_return"]) for r in rows if r.get("eval_return") not in ("", None)
                 and not math.isnan(float(r["eval_return"]))]
        if not kls:
            out.writerow([task, target, cfg["run"]["seed"], evals[-1] if evals else "", "", "", "", "", 0]
                         + [""] * len(GRID))
            continue
        q = statistics.quantiles(kls, n=4)
        out.writerow([task, target, cfg["run"]["seed"], f"{evals[-1]:.1f}" if evals else "",
                      f"{statistics.mean(active):.3f}", f"{statistics.median(kls):.3f}",
                      f"{q[0]:.3f}", f"{q[2]:.3f}", len(active)]
                     + [f"{sum(k < t for k in kls) / len(kls):.2f}" for t in GRID])


if __name__ == "__main__":
    main(sys.argv[1])

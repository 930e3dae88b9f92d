#!/usr/bin/env python3
"""The paper grid's cost on one machine, from short runs of each task.

    bench/grid-cost.sh            # runs them, then this
    python3 bench/grid_cost.py RUNS_DIR [--rounds-from RUN_DIR]

RUNS_DIR holds `mlrl train` runs named <task>-<algorithm> at the paper's
settings (the task files, n = 4), long enough that the reward model has
learned and some iterations follow with neither a rating round nor an
evaluation. From each run's metrics.csv (wall clock per iteration):

- pre: the mean time of an iteration before the model has learned (PEBBLE's
  k-NN reward), the first iteration (start-up) left out;
- steady: the mean time of an iteration after it, with no round and no
  evaluation in it (a run whose model never learned, every rating one
  class, stays in the pre-training regime: steady = pre, an upper bound,
  the k-NN reward costing more than the model's labels);
- a round's extra time: an iteration with a round less the mean of its
  regime (`pre` before the model has learned, `steady` after);
- an evaluation: its eval_s.

A 4M-step run is then pre × its pre-training iterations + steady × the
rest + its rounds (budget / round_size) + 40 evaluations. A short run sees
only the first rounds, when the rated set is small; a fit's time grows with
the ratings it fits (epochs × segments, up to 100 epochs), so round r past
the last measured one, m, is taken as round m's extra time × r / m (the
rated set grows by one round's worth each round). That is about right when
the fits already run their 100 epochs (cartpole-balance: 85–100 epochs
from round 1) and an upper bound when they stop early. `--rounds-from RUN`
takes the measured rounds from a longer run instead, where it has them.
A task without its RbRL run is costed as its RbRL-KL run (an upper bound:
walker-walk's steady iterations were 5.35 s RbRL against 5.39 s RbRL-KL at
1M steps). The grid: ten seeds × n = 3..6 of each (task, algorithm), one
run at a time.
"""
import csv
import sys
import tomllib
from pathlib import Path

TASKS = ["cartpole-balance", "ball_in_cup-catch", "finger-spin", "cheetah-run",
         "walker-walk", "quadruped-walk"]
STEPS = 4_000_000


def rows_of(run):
    with open(run / "metrics.csv") as f:
        return list(csv.DictReader(f))


def phases(run):
    rows = rows_of(run)
    pre, steady, rounds_pre, rounds, evals = [], [], [], [], []
    prev_wall, prev_rounds = 0.0, 0.0
    for i, r in enumerate(rows):
        wall = float(r["wall_s"])
        delta, prev_wall = wall - prev_wall, wall
        n_rounds = float(r.get("rounds") or 0)
        had_round, prev_rounds = n_rounds > prev_rounds, n_rounds
        eval_s = float(r["eval_s"])
        eval_s = eval_s if eval_s > 0.01 else 0.0  # no evaluation: ~1e-7 s
        if eval_s > 0:
            evals.append(eval_s)
        if i == 0:
            continue
        if float(r.get("reward_learned") or 0) == 0:
            if had_round:
                rounds_pre.append(delta - eval_s)
            elif eval_s == 0:
                pre.append(delta)
        elif had_round:
            rounds.append(delta - eval_s)
        elif eval_s == 0:
            steady.append(delta)
    mean = lambda xs: sum(xs) / len(xs) if xs else float("nan")
    s, sp = mean(steady), mean(pre)
    if sp != sp:  # no pre-training iteration but the first (start-up): as steady
        sp = s
    if s != s:  # never learned (one class of ratings so far): the pre-training regime
        s = sp
    # A round's extra time against its iteration's regime (before or after
    # the model has learned), in the order the rounds came.
    extra = [x - sp for x in rounds_pre] + [x - s for x in rounds]
    return {"pre": sp, "steady": s, "round_extra": extra,
            "eval": mean(evals), "n_steady": len(steady)}


def settings(run):
    with open(run / "config.toml", "rb") as f:
        c = tomllib.load(f)
    rollout = c["actors"]["processes"] * c["actors"]["envs_per_process"] * c["ppo"]["steps_per_env"]
    r = c["rating"]
    return c["run"]["task"], rollout, r["pretrain_steps"], r["budget"] // r["round_size"], \
        c["eval"]["every_steps"]


def main():
    args = sys.argv[1:]
    runs = Path(args[0])
    long = Path(args[args.index("--rounds-from") + 1]) if "--rounds-from" in args else None
    print(f"{'task':<18} {'algo':<8} {'pre s/it':>8} {'steady s/it':>11} {'n':>3} "
          f"{'round s':>8} {'eval s':>7} {'4M run min':>10}")
    grid_h = 0.0
    for task in TASKS:
        for algo in ["rbrl", "rbrl-kl"]:
            run = runs / f"{task}-{algo}"
            costed_as = algo
            if not (run / "metrics.csv").is_file():
                run, costed_as = runs / f"{task}-rbrl-kl", "rbrl-kl"
            if not (run / "metrics.csv").is_file():
                print(f"{task:<18} {algo:<8} (no run)")
                continue
            p = phases(run)
            _, rollout, pretrain, n_rounds, every = settings(run)
            iterations = STEPS // rollout
            pre_it = -(-pretrain // rollout)
            measured = p["round_extra"]
            if long and settings(long)[0] == task:
                measured = phases(long)["round_extra"]
            m = len(measured)
            extra = measured[:n_rounds] + [measured[-1] * r / m for r in range(m + 1, n_rounds + 1)]
            total = pre_it * p["pre"] + (iterations - pre_it) * p["steady"] + sum(extra) \
                + (STEPS // every) * p["eval"]
            grid_h += 10 * 4 * total / 3600
            note = "" if costed_as == algo else f"  (as {costed_as})"
            print(f"{task:<18} {algo:<8} {p['pre']:>8.2f} {p['steady']:>11.2f} {p['n_steady']:>3} "
                  f"{sum(extra) / n_rounds:>8.1f} {p['eval']:>7.2f} {total / 60:>10.1f}{note}")
    print(f"grid (6 tasks x n = 3..6 x RbRL, RbRL-KL x 10 seeds = 480 runs), one at a time: "
          f"{grid_h:.0f} h")


if __name__ == "__main__":
    main()

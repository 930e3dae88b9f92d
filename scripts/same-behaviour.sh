#!/usr/bin/env bash
# Do two builds train the same runs? For refactors that must not change
# behaviour (issue 27): four short cartpole-balance rating runs (RbRL and
# RbRL-KL, paper and calibrated protocol, the history query pool), 48k steps
# each, trained by each build; then metrics.csv, rating_metrics.csv and
# eval.csv compared cell for cell (time columns aside) and ratings.jsonl as
# (segment, class, applied). About a minute a build on 2 cores.
#
#   scripts/same-behaviour.sh OLD_BIN_DIR NEW_BIN_DIR [OUT]
#   e.g. scripts/same-behaviour.sh /tmp/old/release target/release
#
# NEW_SETS (space-separated key=value) adds --set overrides to the new
# build's runs only, for a key the old build does not have, e.g.
# NEW_SETS=learner.update=libtorch against a build from before the faer
# update (session 15).
#
# Exit 0 when every file agrees, 1 otherwise (the differing columns listed).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
old=$1 new=$2 out=${3:-$(mktemp -d)}
train() { # BIN DIR [--set KEY=VALUE ...]
  local bin=$1 dir=$2
  shift 2
  for algo in rbrl rbrl-kl; do
    for proto in paper calibrated; do
      "$bin/mlrl" train --config configs/cartpole-balance.toml --run-dir "$dir/$algo-$proto" --force \
        --set run.algorithm=$algo --set run.total_steps=48000 --set rating.protocol=$proto \
        --set eval.every_steps=16000 --set eval.episodes=2 --set actors.processes=1 \
        --set actors.envs_per_process=8 --set ppo.steps_per_env=250 --set ppo.minibatch=250 \
        --set 'ppo.policy_hidden=[64,64]' --set 'ppo.value_hidden=[64,64]' \
        --set rating.classes=4 --set rating.pretrain_steps=8000 --set rating.round_every_steps=8000 \
        --set rating.round_size=60 --set rating.budget=180 --set 'reward.hidden=[32,32]' \
        --set learner.threads=1 --set reward.query_pool=history "$@" > "$dir/$algo-$proto.log" 2>&1
    done
  done
}
mkdir -p "$out/old" "$out/new"
train "$old" "$out/old"
new_sets=()
for kv in ${NEW_SETS:-}; do new_sets+=(--set "$kv"); done
train "$new" "$out/new" "${new_sets[@]}"
python3 - "$out/old" "$out/new" <<'PY'
import csv, json, sys
a, b = sys.argv[1], sys.argv[2]
time = {"wall_s", "sps", "collect_s", "update_s", "eval_s", "checkpoint_s", "fit_s", "wait_s"}
bad = 0
for run in ["rbrl-paper", "rbrl-calibrated", "rbrl-kl-paper", "rbrl-kl-calibrated"]:
    for f in ["metrics.csv", "rating_metrics.csv", "eval.csv"]:
        ra = list(csv.DictReader(open(f"{a}/{run}/{f}")))
        rb = list(csv.DictReader(open(f"{b}/{run}/{f}")))
        diffs = {"rows"} if len(ra) != len(rb) else set()
        for x, y in zip(ra, rb):
            if x.keys() != y.keys():
                diffs.add("header")
            diffs |= {k for k in x if k not in time and x[k] != y.get(k)}
        print(f"{run} {f}: {len(ra)} rows, " + ("same" if not diffs else f"DIFFER in {sorted(diffs)}"))
        bad += bool(diffs)
    key = lambda p: sorted((d["id"], d["class"], d["applied"]) for d in map(json.loads, open(p)))
    same = key(f"{a}/{run}/ratings.jsonl") == key(f"{b}/{run}/ratings.jsonl")
    print(f"{run} ratings.jsonl: " + ("same" if same else "DIFFER"))
    bad += not same
sys.exit(1 if bad else 0)
PY

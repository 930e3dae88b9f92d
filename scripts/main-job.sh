#!/usr/bin/env bash
# The main job's steps, for `./dev run` (release binaries, configs/demo) and
# for its test (tests/main_job.rs: debug binaries, a budget-sized sweep):
#
#   scripts/main-job.sh BIN_DIR SWEEP_FILE OUT_DIR [mlrl sweep args]
#
# the sweep, its report, the ratings of the first RbRL-KL run exported to CSV,
# and one line saying where the report is and what it shows.
set -euo pipefail
bin=$1 sweep=$2 out=$3
shift 3
# Finished runs are skipped, so running it again only rewrites the report.
"$bin/mlrl" sweep "$sweep" --dir "$out" "$@"
"$bin/mlrl" report "$out"
# The ratings the simulated rater gave one RbRL-KL run, as people's would be.
run=$out/runs/cartpole-balance_rbrl-kl_s0
"$bin/mlrl" ratings export "$run" --format csv --out "$run/ratings.csv"
python3 - "$out" <<'PY'
import csv, sys
out = sys.argv[1]
# Algorithms the sweep ran (the table also lists the paper's others).
rows = [r for r in csv.DictReader(open(f"{out}/report/table2.csv")) if r["seeds"] != "0"]
def cell(r):
    if not r["mean"]:
        return f"{r['algorithm']} (no finished run)"
    text = f"{r['algorithm']} {float(r['mean']):.0f} ± {float(r['se']):.0f}"
    if r["paper_mean"]:
        text += f" (paper {float(r['paper_mean']):.0f} ± {float(r['paper_se']):.0f})"
    return text
print(f"mlrl: {out}/report/report.md — cartpole-balance final return: "
      + "; ".join(cell(r) for r in rows))
PY

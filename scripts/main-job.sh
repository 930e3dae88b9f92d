#!/usr/bin/env bash
# The main job's steps, for `./dev run` (release binaries, configs/demo) and
# for its test (tests/main_job.rs: debug binaries, budget-sized sweeps):
#
#   scripts/main-job.sh BIN_DIR OUT_DIR SWEEP_FILE [SWEEP_FILE ...]
#
# each sweep into OUT_DIR/<its name> (the first is the main sweep, the others
# its floor), one report over all of them in OUT_DIR/report, the ratings of
# the first RbRL-KL run exported to CSV, and one line saying where the report
# is and what it shows.
set -euo pipefail
bin=$1 out=$2
shift 2
main=""
for sweep in "$@"; do
  name=$(sed -n 's/^name *= *"\(.*\)"/\1/p' "$sweep" | head -1)
  # Finished runs are skipped, so running it again only rewrites the report.
  "$bin/mlrl" sweep "$sweep" --dir "$out/$name"
  main=${main:-$out/$name}
done
"$bin/mlrl" report "$out"
# The ratings the simulated rater gave one RbRL-KL run, as people's would be.
run=$main/runs/cartpole-balance_rbrl-kl_s0
"$bin/mlrl" ratings export "$run" --format csv --out "$run/ratings.csv"
python3 - "$out" <<'PY'
import csv, sys
out = sys.argv[1]
def num(x, digits=0):
    return f"{float(x):.{digits}f}"
# The algorithms the sweeps ran (the table also lists the paper's others).
rows = [r for r in csv.DictReader(open(f"{out}/report/table2.csv"))
        if r["seeds"] != "0" and r.get("protocol", "") != "floor"]
floors = {(r["task"], r["algorithm"], r["n"], r["protocol"]): r
          for r in csv.DictReader(open(f"{out}/report/floor_ceiling.csv"))}
def cell(r):
    if not r["mean"]:
        return f"{r['algorithm']} (no finished run)"
    text = f"{r['algorithm']} {num(r['mean'])} ± {num(r['se'])}"
    fc = floors.get((r["task"], r["algorithm"], r["n"], r.get("protocol", "")))
    if fc and fc.get("floor_mean"):
        text += f" (floor {num(fc['floor_mean'])} ± {num(fc['floor_se'])}"
        if fc.get("p_above_floor"):
            text += f", p {float(fc['p_above_floor']):.2g} above it"
        text += ")"
    if r["paper_mean"]:
        text += f" (paper {num(r['paper_mean'])} ± {num(r['paper_se'])})"
    return text
print(f"mlrl: {out}/report/report.md — cartpole-balance final return: "
      + "; ".join(cell(r) for r in rows))
PY

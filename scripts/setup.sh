#!/usr/bin/env bash
# Provisions everything mlrl needs to build and run, into the checkout (git-ignored
# .deps/) and from the machine's packages (apt). Idempotent: a second run checks
# stamps and installed packages and exits without installing anything. Needs
# sudo (or root) the first time, for apt.
#
#   scripts/setup.sh run      # what ./dev run needs: build, train, rate (simulated), report
#   scripts/setup.sh [test]   # that and what only the tests use (./dev test)
#
# What it sets up:
#   1. apt, for both: the C compiler for MuJoCo's shim, EGL with Mesa's
#      software OpenGL (the actors crate links it; segments render headless),
#      a font (the report's PNG plots, rendered in process by resvg; SQLite, the raters'
#      store, is built in: rusqlite's `bundled`). For the tests also: ffmpeg (segment videos, `mlrl rollout
#      --video`), SLURM with munge (the sweep's cluster executor and its
#      one-node test cluster), Chromium and Node.js (the web rater's browser test).
#   2. .deps/venv: python venv with scripts/requirements.txt (mujoco 3.17.0,
#      dm_control 1.0.50, torch 2.13.0, all pinned; torch is the learner's
#      libtorch and, from PyPI, its CUDA build: several GB once, pip's cache after).
#   3. .deps/mujoco/{lib,include}: links to the wheel's libmujoco.so.3.17.0 and headers.
#   4. for the tests: .deps/node: playwright-core (pinned) from npm, which drives
#      Debian's Chromium in the browser test.
# The Rust crates come from crates.io through cargo (Cargo.lock pins them).
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
deps="$root/.deps"
mkdir -p "$deps"
say() { printf 'setup: %s\n' "$*" >&2; }

# --- 1. Debian packages ---------------------------------------------------------
mode=${1:-test}
case $mode in
  run | test) ;;
  *) echo "usage: scripts/setup.sh [run|test]" >&2; exit 2 ;;
esac
apt_pkgs=(gcc g++ libc6-dev libegl1 libgl1-mesa-dri libegl-dev
  fonts-dejavu-core)
if [ "$mode" = test ]; then
  apt_pkgs+=(ffmpeg slurm-wlm munge chromium)
  # Node.js and npm: the machine's own if it has them, else Debian's.
  command -v npm >/dev/null || apt_pkgs+=(nodejs npm)
fi
missing=()
for p in "${apt_pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed' || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  say "installing Debian packages: ${missing[*]}"
  sudo_=""; [ "$(id -u)" -eq 0 ] || sudo_="sudo"
  $sudo_ apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo_ apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

# --- 2. Python venv -------------------------------------------------------------
req="$root/scripts/requirements.txt"
stamp="$deps/venv/.mlrl-requirements.sha256"
# MLRL_TORCH_INDEX: a package index to take torch from instead of PyPI, e.g.
# https://download.pytorch.org/whl/cpu for the CPU-only build (about 200 MB
# where PyPI's build brings some 3 GB of CUDA libraries; the learner runs on
# the CPU either way). Its torch 2.13.0+cpu satisfies the pin torch==2.13.0.
torch_index=${MLRL_TORCH_INDEX:-}
want=$( (cat "$req"; echo "torch index: $torch_index") | sha256sum | cut -d' ' -f1)
if [ ! -x "$deps/venv/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  say "creating .deps/venv from scripts/requirements.txt (a few minutes the first time)"
  [ -x "$deps/venv/bin/python" ] || python3 -m venv "$deps/venv"
  if [ -n "$torch_index" ]; then
    torch_pin=$(grep -E '^torch==' "$req")
    say "torch from $torch_index ($torch_pin)"
    "$deps/venv/bin/pip" install -q --disable-pip-version-check --index-url "$torch_index" "$torch_pin" >&2
  fi
  "$deps/venv/bin/pip" install -q --disable-pip-version-check -r "$req" 2>&1 \
    | grep -v "is ignored: it is neither a file nor a directory" >&2 || true
  "$deps/venv/bin/python" -c "import mujoco, dm_control, torch, iceoryx2" \
    || { say "the venv does not import mujoco, dm_control, torch and iceoryx2"; exit 1; }
  echo "$want" > "$stamp"
fi

# --- 3. MuJoCo library and headers from the wheel -------------------------------
wheel=$("$deps/venv/bin/python" - <<'PY'
import importlib.util, os
print(os.path.dirname(importlib.util.find_spec("mujoco").origin))
PY
)
[ -f "$wheel/libmujoco.so.3.17.0" ] || { say "no libmujoco.so.3.17.0 in $wheel"; exit 1; }
mkdir -p "$deps/mujoco/lib"
ln -sfn "$wheel/libmujoco.so.3.17.0" "$deps/mujoco/lib/libmujoco.so.3.17.0"
ln -sfn libmujoco.so.3.17.0 "$deps/mujoco/lib/libmujoco.so"
ln -sfn "$wheel/include" "$deps/mujoco/include"

# --- 3b. libtorch from the torch wheel (tch's LIBTORCH, see .cargo/config.toml) --
torch_dir=$("$deps/venv/bin/python" - <<'PY'
import importlib.util, os
print(os.path.dirname(importlib.util.find_spec("torch").origin))
PY
)
[ -d "$torch_dir/lib" ] || { say "no lib/ in $torch_dir"; exit 1; }
ln -sfn "$torch_dir" "$deps/libtorch"

# --- 4. playwright-core for the browser test ------------------------------------
pw_version=1.66.0
if [ "$mode" = test ] && [ "$(cat "$deps/node/.mlrl-playwright" 2>/dev/null)" != "$pw_version" ]; then
  say "installing playwright-core $pw_version into .deps/node"
  mkdir -p "$deps/node"
  (cd "$deps/node" && npm install --no-audit --no-fund --silent "playwright-core@$pw_version" >/dev/null)
  echo "$pw_version" > "$deps/node/.mlrl-playwright"
fi

#!/usr/bin/env bash
# Provisions everything mlrl needs to build and run, into the checkout (git-ignored
# .deps/) and, for the Rust crates, from Debian's packages. Idempotent: a second run
# checks stamps and exits without installing anything.
#
#   scripts/setup.sh          # called by ./dev run and ./dev test; safe to call by hand
#
# What it sets up:
#   1. apt: Debian's packaged Rust crates (librust-*-dev), which .cargo/config.toml
#      uses as the crates.io source, the C compiler for MuJoCo's shim, EGL
#      with Mesa's software OpenGL for headless rendering of segments, SQLite
#      (the web rater's store), ffmpeg (segment videos), rsvg-convert and a font
#      (the report's PNG plots), SLURM with munge (the sweep's cluster executor
#      and its one-node test cluster), Chromium (the web rater's browser test).
#   2. .deps/venv: python venv with scripts/requirements.txt (mujoco 3.17.0,
#      dm_control 1.0.50, torch 2.13.0, all pinned).
#   3. .deps/mujoco/{lib,include}: links to the wheel's libmujoco.so.3.17.0 and headers.
#   4. .deps/node: playwright-core (pinned) from npm, which drives Debian's Chromium
#      in the browser test.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
deps="$root/.deps"
mkdir -p "$deps"
say() { printf 'setup: %s\n' "$*" >&2; }

# --- 1. Debian packages ---------------------------------------------------------
apt_pkgs=(gcc g++ libc6-dev libegl1 libgl1-mesa-dri libegl-dev libsqlite3-dev
  ffmpeg librsvg2-bin fonts-dejavu-core slurm-wlm munge chromium)
# Node.js and npm: the machine's own if it has them, else Debian's.
command -v npm >/dev/null || apt_pkgs+=(nodejs npm)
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
want=$(sha256sum "$req" | cut -d' ' -f1)
if [ ! -x "$deps/venv/bin/python" ] || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  say "creating .deps/venv from scripts/requirements.txt (a few minutes the first time)"
  [ -x "$deps/venv/bin/python" ] || python3 -m venv "$deps/venv"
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
if [ "$(cat "$deps/node/.mlrl-playwright" 2>/dev/null)" != "$pw_version" ]; then
  say "installing playwright-core $pw_version into .deps/node"
  mkdir -p "$deps/node"
  (cd "$deps/node" && npm install --no-audit --no-fund --silent "playwright-core@$pw_version" >/dev/null)
  echo "$pw_version" > "$deps/node/.mlrl-playwright"
fi

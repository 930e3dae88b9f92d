#!/usr/bin/env bash
# Peer benchmark (issue 3): SB3 PPO on dm_control, in its own venv.
# Usage: bench/peer/run.sh [sb3_dmc.py options], e.g. --task walker-walk --iterations 2
# Creates bench/peer/.venv if missing and installs requirements.txt into it;
# skips the install when the stamp matches the requirements' sha256.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
venv="$here/.venv"
req="$here/requirements.txt"
stamp="$venv/.requirements.sha256"
python="${PYTHON:-python3}"

if [ ! -x "$venv/bin/python" ]; then
    "$python" -m venv "$venv"
fi
want="$(sha256sum "$req" | cut -d' ' -f1)"
if [ "$(cat "$stamp" 2>/dev/null || true)" != "$want" ]; then
    echo "peer: installing $req into $venv" >&2
    "$venv/bin/python" -m pip install --quiet -r "$req"
    echo "$want" > "$stamp"
fi
exec "$venv/bin/python" "$here/sb3_dmc.py" "$@"

#!/usr/bin/env bash
# cargo-deny over the dependency tree, with deny.toml: licences (permissive
# only), bans (duplicate versions warned, wildcards refused), sources
# (crates.io only) and RustSec advisories. Installs cargo-deny (pinned, from
# crates.io) into .deps/cargo the first time; a no-op install after.
#
#   scripts/deny.sh            # every check; `.ci/run` runs it after the tests
#
# The advisory database is a git repository on github.com. Where github.com
# cannot be reached (this project's machines reach crates.io, PyPI, Debian
# and npm only) the advisories check is skipped and the script says so;
# the other checks need nothing but Cargo.lock and the registry.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
version=0.22.3
bin="$root/.deps/cargo/bin/cargo-deny"
if [ "$("$bin" --version 2>/dev/null)" != "cargo-deny $version" ]; then
  echo "deny: installing cargo-deny $version into .deps/cargo (a few minutes, once)" >&2
  cargo install --quiet --locked --root "$root/.deps/cargo" cargo-deny --version "$version"
fi
checks=(bans licenses sources)
if timeout 10 git ls-remote https://github.com/rustsec/advisory-db HEAD >/dev/null 2>&1; then
  checks+=(advisories)
else
  echo "deny: advisories skipped: github.com (the RustSec advisory database) cannot be reached" >&2
fi
"$bin" --log-level error check "${checks[@]}"
echo "deny: ${checks[*]} ok" >&2

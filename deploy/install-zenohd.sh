#!/usr/bin/env bash
# Builds the Zenoh router `zenohd` of the same Zenoh release as sarmap (1.10.2) from crates.io
# and installs it under .tools/ (not on the PATH; the mesh tests and deploy/mesh/ find it there).
# Idempotent: a second run only checks the version. `--release` builds the optimised router for
# the field and the mesh benchmark (deploy/bench-mesh.sh); without it an unoptimised build, which
# compiles in about half the time and is what the tests use.
#   bash deploy/install-zenohd.sh [--release]
# Prints the path of the binary on its last line.
set -euo pipefail
cd "$(dirname "$0")/.."
version=1.10.2
profile=debug
flags=(--debug)
if [ "${1:-}" = "--release" ]; then
  profile=release
  flags=()
fi
root="$PWD/.tools/zenohd-$version-$profile"
bin="$root/bin/zenohd"
if [ -x "$bin" ] && "$bin" --version 2>/dev/null | grep -q "v$version"; then
  echo "$bin"
  exit 0
fi
echo "==> cargo install zenohd $version ($profile; several minutes on 2 cores, done once)" >&2
# Its own target directory: the router's lock file resolves other versions than the workspace's,
# and sharing target/ would only serialise the two builds on cargo's lock.
CARGO_TARGET_DIR="$PWD/.tools/zenohd-build" cargo install zenohd --version "$version" --locked \
  "${flags[@]}" --root "$root" --quiet >&2
rm -rf "$PWD/.tools/zenohd-build"
"$bin" --version >&2
echo "$bin"

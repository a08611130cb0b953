#!/usr/bin/env bash
# Installs what the tests need, checks formatting and clippy (warnings are errors), then runs
# every test: Rust (unit, integration, real Zenoh on loopback, real SQLite files, real ONNX
# Runtime), Python (the example publisher and the Rerun recording reader, run by the Rust tests)
# and the browser tests (Playwright driving Debian's headless Chromium).
set -euo pipefail
cd "$(dirname "$0")/.."
bash deploy/install-test-deps.sh

# Tests that need an external part fail loudly instead of skipping when it is missing.
export SARMAP_REQUIRE_EXTERNAL=1
export SARMAP_PYTHON="$PWD/.venv/bin/python"
ORT_DYLIB_PATH="$(ls "$PWD"/.venv/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so.* 2>/dev/null | head -n1 || true)"
export ORT_DYLIB_PATH
export CHROMIUM_PATH="${CHROMIUM_PATH:-$(command -v chromium)}"
export CARGO_TERM_COLOR=never

echo "==> cargo fmt --check"
cargo fmt --all -- --check
echo "==> cargo clippy"
cargo clippy --workspace --all-targets --locked -- -D warnings
echo "==> cargo test"
# Includes the fault suite (about 30 s of the server's tests, no privileges needed):
# crates/server/tests/{kill9,disk_full,clock_skew,overload}.rs, SIGKILL under load, a full disk
# (RLIMIT_FSIZE), robot clock skew and overload; docs/server.md says what each checks.
cargo test --workspace --locked
# `cargo test` built target/debug/sarmap for the CLI's integration tests; the browser tests use
# that binary (a separate `cargo build --bin sarmap` would resolve features differently and
# rebuild half the dependency tree).
test -x target/debug/sarmap || { echo "target/debug/sarmap missing after cargo test" >&2; exit 1; }
if [ -f tests/web/package.json ]; then
  echo "==> browser tests"
  (cd tests/web && SARMAP_BIN="$PWD/../../target/debug/sarmap" node --test --test-concurrency=1)
fi
echo "==> all tests passed"

#!/usr/bin/env bash
# Installs what the reference evaluations need beyond the test dependencies: Stone Soup, for
# examples/python/stonesoup_reference.py (docs/evaluation.md). Not needed by the test suite.
# Run after deploy/install-test-deps.sh (which makes .venv with numpy and shapely).
set -euo pipefail
cd "$(dirname "$0")/.."
if [ ! -x .venv/bin/python ]; then
  echo "no .venv: run deploy/install-test-deps.sh first" >&2
  exit 1
fi
echo "==> pip install stonesoup==1.9.1"
.venv/bin/pip install -q --disable-pip-version-check "stonesoup==1.9.1"
echo "==> evaluation dependencies ready"

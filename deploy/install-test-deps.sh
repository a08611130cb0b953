#!/usr/bin/env bash
# Installs everything the test suite needs on a fresh Debian machine (CI included):
# system packages (Chromium for the browser tests, ffmpeg for the agent's video input, openssl
# for the Zenoh TLS tests' certificates),
# a Python virtual environment with the pinned test packages (ONNX Runtime, onnx, eclipse-zenoh,
# rerun-sdk, ...), the Ultralytics sample photos, the Node packages of the browser tests, and the
# Zenoh router zenohd (built from crates.io, deploy/install-zenohd.sh).
# Idempotent: a second run only checks.
set -euo pipefail
cd "$(dirname "$0")/.."

need_apt=()
command -v chromium >/dev/null 2>&1 || need_apt+=(chromium)
command -v ffmpeg >/dev/null 2>&1 || need_apt+=(ffmpeg)
# deploy/make-test-certs.sh (the Zenoh TLS/access-control tests make their certificates with it)
command -v openssl >/dev/null 2>&1 || need_apt+=(openssl)
if [ ${#need_apt[@]} -gt 0 ]; then
  echo "==> apt-get install ${need_apt[*]}"
  export DEBIAN_FRONTEND=noninteractive
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${need_apt[@]}" >/dev/null
fi

if [ ! -x .venv/bin/python ]; then
  echo "==> python venv"
  python3 -m venv .venv
fi
echo "==> pip install -r tests/requirements.txt"
.venv/bin/pip install -q --disable-pip-version-check -r tests/requirements.txt

# The Ultralytics wheel ships two real photos (bus.jpg, zidane.jpg) used by the agent's pipeline
# tests. Installing ultralytics would pull torch, so only the wheel is fetched and unpacked.
assets=.venv/share/ultralytics-assets
if [ ! -f "$assets/bus.jpg" ]; then
  echo "==> ultralytics sample photos"
  tmp=$(mktemp -d)
  .venv/bin/pip download -q --no-deps --disable-pip-version-check -d "$tmp" "ultralytics==8.4.190"
  mkdir -p "$assets"
  .venv/bin/python - "$tmp" "$assets" <<'PY'
import glob, sys, zipfile
wheel = glob.glob(sys.argv[1] + "/ultralytics-*.whl")[0]
with zipfile.ZipFile(wheel) as z:
    for name in ("bus.jpg", "zidane.jpg"):
        with open(f"{sys.argv[2]}/{name}", "wb") as f:
            f.write(z.read(f"ultralytics/assets/{name}"))
PY
  rm -rf "$tmp"
fi

if [ -f tests/web/package.json ]; then
  echo "==> npm install (tests/web)"
  (cd tests/web && if [ -f package-lock.json ]; then npm ci --silent --no-audit --no-fund; else npm install --silent --no-audit --no-fund; fi)
fi
# The Zenoh router for the multi-station tests (crates/cli/tests/mesh.rs), built once and kept
# under .tools/.
bash deploy/install-zenohd.sh >/dev/null
echo "==> test dependencies ready"

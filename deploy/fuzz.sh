#!/usr/bin/env bash
# Fuzzes every decoder and calibration parser (targets in fuzz/fuzz_targets) for a fixed time
# each, like a benchmark: not part of the test suite. Usage: deploy/fuzz.sh [SECONDS] [TARGET...]
# (default 60 s per target, all targets). Needs the nightly toolchain and cargo-fuzz; installs
# both when missing. Prints executions, coverage, corpus size and crashes per target; exits 1
# if any target crashed (the input is kept under fuzz/artifacts/<target>/).
# The committed seed corpus is fuzz/seeds/<target> (regenerate the protocol seeds with
# `cargo run -p sarmap-eval --example fuzz_seeds -- fuzz/seeds`); the working corpus that grows
# while fuzzing is fuzz/corpus/<target> (not committed).
set -euo pipefail
cd "$(dirname "$0")/.."
secs=${1:-60}
shift || true
rustup toolchain list | grep -q '^nightly' || rustup toolchain install nightly --profile minimal
command -v cargo-fuzz >/dev/null 2>&1 || cargo install cargo-fuzz --locked
targets=("$@")
if [ ${#targets[@]} -eq 0 ]; then
  mapfile -t targets < <(cargo +nightly fuzz list)
fi
echo "==> building ${#targets[@]} targets"
cargo +nightly fuzz build >/dev/null
failed=0
printf '%-16s %12s %10s %8s %8s %8s\n' target executions "exec/s" cov corpus crashes
for t in "${targets[@]}"; do
  mkdir -p "fuzz/corpus/$t" "fuzz/seeds/$t"
  log=$(mktemp)
  if cargo +nightly fuzz run "$t" "fuzz/corpus/$t" "fuzz/seeds/$t" -- \
      -max_total_time="$secs" -print_final_stats=1 -max_len=65536 >"$log" 2>&1; then
    crashes=0
  else
    crashes=$(ls "fuzz/artifacts/$t" 2>/dev/null | wc -l)
    [ "$crashes" -gt 0 ] || crashes="error"
    failed=1
    tail -n 30 "$log" >&2
  fi
  execs=$(grep -oP 'stat::number_of_executed_units:\s*\K[0-9]+' "$log" | tail -1 || true)
  rate=$(grep -oP 'stat::average_exec_per_sec:\s*\K[0-9]+' "$log" | tail -1 || true)
  cov=$(grep -oP '#[0-9]+\s+DONE\s+cov: \K[0-9]+' "$log" | tail -1 || true)
  corpus=$(ls "fuzz/corpus/$t" | wc -l)
  printf '%-16s %12s %10s %8s %8s %8s\n' "$t" "${execs:-?}" "${rate:-?}" "${cov:-?}" "$corpus" "$crashes"
  rm -f "$log"
done
exit $failed

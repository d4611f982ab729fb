#!/usr/bin/env bash
# Regenerates every figure of docs/performance.md: runs each command the page names, section
# by section, and keeps its output in OUT (default target/performance/) as NN-section.txt,
# each headed by the command, the machine (CPU model, cores, kernel) and the load just before
# it ran. The page is then updated from those files; nothing here edits it.
#
#   tools/scripts/performance.sh [--list] [--only SECTION] [OUT]
#
# --list prints the commands without running them; --only runs one section (estimation,
# tracker, identification, sim, recordings, control, bridge, latency, survival, rt). The whole
# page takes about 75 minutes on the 2-core development VM (the 10-minute estimation run, the
# soaks and the bridge soaks are most of it). A command that fails is reported and the rest
# still run; the script exits 1 if any failed. Needs `cargo build --release --workspace` and
# the Python packages of .ci/run for the two Python checks.
set -uo pipefail
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
cd "$ROOT"
LIST=0
ONLY=""
OUT=""
while [ $# -gt 0 ]; do
  case "$1" in
    --list) LIST=1 ;;
    --only) ONLY="$2"; shift ;;
    -h|--help) sed -n '2,14p' "$0"; exit 0 ;;
    *) OUT="$1" ;;
  esac
  shift
done
OUT=${OUT:-$ROOT/target/performance}
ST=$ROOT/target/release/steadytip
DATA=$ROOT/../shared/data
PIEZO=$DATA/piezo-picma-p885
export OUT ST DATA PIEZO

# section|command, in the page's order; each runs in its own bash with $OUT, $ST, $DATA and
# $PIEZO set.
COMMANDS=$(cat <<'EOF'
estimation|$ST bench estimation --duration 600 --json
estimation|$ST bench estimation --config config/sim-gyro.toml --pose-duration 0
estimation|cargo test --release -p steadytip-models --lib kinematics -- --nocapture
estimation|$ST bench estimation --pose-duration 0
estimation|for sc in hold ferrous-tool; do $ST bench estimation --scenario $sc --duration 20 --pose-duration 0; $ST bench estimation --scenario $sc --duration 20 --pose-duration 0 --config config/sim-gyro.toml; done
estimation|cargo bench -p steadytip-models --bench estimation -- --warm-up-time 1 --measurement-time 3
tracker|$ST bench estimation
identification|cargo test --release -p steadytip --test identify_blind -- --nocapture
identification|cargo test --release -p steadytip-analysis --test identify -- --nocapture
identification|cargo test --release -p steadytip --test identify identified -- --nocapture
identification|$ST identify --bench
sim|$ST sim --scenario hold --duration 60 --record $OUT/s.mcap
sim|cargo run --release -p steadytip-sim --example throughput
sim|cargo test --release -p steadytip-sim --test calibration -- --nocapture
sim|cargo test --release -p steadytip-sim --test imu -- --nocapture
sim|cargo run --release -p steadytip-sim --example piezo_loops
sim|cargo test --release -p steadytip-sim --test replay -- --nocapture
recordings|python3 tests/python/ahrs_compare.py --assert-better
recordings|python3 tests/python/allan_check.py
recordings|$ST fit-hysteresis $PIEZO/Model_Vi_Do.dat --compare --model mpi --creep --pre-drive-v 0 --track $PIEZO/Test_Vi_Do_Di.dat --out $OUT/actuator.toml
recordings|cargo bench -p steadytip-models --bench hysteresis
recordings|$ST bench tremor --data $DATA/tremor-m2s2
recordings|cargo bench -p steadytip-models --bench tremor
control|$ST sim --scenario calibration --duration 100 --record $OUT/cal.mcap -q && $ST calibrate $OUT/cal.mcap --out $OUT/calib.toml
control|$ST run --config config/default.toml --clock lockstep --duration 10
control|$ST bench hysteresis
control|$ST bench control --breakdown
control|$ST bench control --tasks replay --breakdown
control|$ST bench control --tasks hold --vs-run
control|$ST bench control --config config/itrem.toml --sensing imu
control|$ST bench experiments
control|$ST run --config config/default.toml --clock lockstep --duration 20
bridge|cargo test --release -p steadytip-bridge --test bridge -- --nocapture
bridge|tools/scripts/bridge-soak.sh 60 udp
bridge|tools/scripts/bridge-soak.sh 60 pty
latency|$ST latency --live --baseline --duration 8 --config config/default.toml
latency|$ST run --config config/default.toml --duration 10
survival|$ST soak --duration 60 --kills 20 --stalls 10 --corrupts 5 --load 1 --rogue --seed 3 --json
survival|$ST soak --duration 60 --kills 100 --corrupts 25 --seed 7 --json
survival|tools/scripts/bridge-soak.sh 20 udp
survival|$ST run --duration 10 --summary-json $OUT/quiet.json
survival|taskset -c 1 sh -c 'while :; do :; done' & hog=$!; $ST run --duration 10 --summary-json $OUT/hog.json; s=$?; kill $hog; exit $s
rt|taskset -c 1 perf bench sched pipe -l 20000
EOF
)

machine() {
  local model cores
  model=$(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2- | sed 's/^ *//')
  cores=$(nproc)
  echo "machine: $model, $cores cores, kernel $(uname -r), load $(cut -d' ' -f1-3 /proc/loadavg)"
}

[ "$LIST" = 1 ] || mkdir -p "$OUT"
n=0
failed=0
while IFS='|' read -r section cmd; do
  [ -n "$ONLY" ] && [ "$section" != "$ONLY" ] && continue
  n=$((n + 1))
  if [ "$LIST" = 1 ]; then
    printf '%-15s %s\n' "$section" "$cmd"
    continue
  fi
  file=$(printf '%s/%02d-%s.txt' "$OUT" "$n" "$section")
  {
    echo "command: $cmd"
    machine
    echo
  } >"$file"
  t0=$(date +%s)
  if bash -c "$cmd" >>"$file" 2>&1; then
    status=ok
  else
    status="FAILED (exit $?)"
    failed=$((failed + 1))
  fi
  printf '%02d %-15s %-18s %4ds  %s\n' "$n" "$section" "$status" $(($(date +%s) - t0)) "$cmd"
done <<<"$COMMANDS"
[ "$LIST" = 1 ] && exit 0
echo "outputs in $OUT; $failed of $n commands failed"
[ "$failed" = 0 ]

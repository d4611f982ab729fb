#!/usr/bin/env bash
# The pipeline over the bridge and the device emulator for 60 s (or $1 s) on UDP or a pty
# ($2 = udp | pty), 1 % loss + 0.2 % reordering (+ 0.2 % each of corrupt, truncated and
# wrong-version frames on the pty), device clock 1234 s ahead and 80 ppm fast, 50 µs jitter;
# then, back to back, the simulator pipeline on the same scenario (the emulator's physics is
# the `[sim]` defaults: seed 1, `hold`, as in config/default.toml) with the same placement and
# calibration files.
# Prints the bridge's counters beside the emulator's injected faults, the clock error, the
# latency, and a verdict line: deadline misses ≤ 1 % of the samples and tip error ≤ 1.5× the
# simulator pipeline's. Exits 1 when the verdict fails. Needs `cargo build --release
# --workspace` first.
#
# The emulator stands in for external hardware, which has a clock and a CPU of its own: it is
# pinned off the chain's CPU (EMU_CPU, default 0; the chain runs on CPU 1) and runs SCHED_FIFO
# (EMU_RT_PRIORITY, default 20; 0 = normal scheduler) where the process may, so a busy host
# delays the pipeline under test, not the device's sampling. At FIFO it wakes on time, so it
# spins only 30 µs before each sampling instant (its default 100 µs took a third of the
# logger's CPU).
# Both runs use `[run] realtime_priority` = RT_PRIORITY (default 10, SCHED_FIFO along the
# chain, as the loaded runs of docs/performance.md did; RT_PRIORITY=0: the normal scheduler, where the misses
# follow the host's load, the simulator pipeline's as much as the bridge's).
# Environment: SIM_TIP_UM=X uses X as the simulator figure instead of measuring it; KEEP=1
# keeps the work folder.
set -euo pipefail
DUR=${1:-60}
LINK=${2:-udp}
ROOT=$(cd "$(dirname "$0")/../.." && pwd)
BIN=${BIN:-$ROOT/target/release}
EMU_CPU=${EMU_CPU:-0}
EMU_RT_PRIORITY=${EMU_RT_PRIORITY:-20}
RT_PRIORITY=${RT_PRIORITY:-10}
DIR=$(mktemp -d)
EMU=
cleanup() {
  [ -n "$EMU" ] && kill "$EMU" 2>/dev/null || true
  if [ "${KEEP:-0}" = 1 ]; then echo "work folder kept: $DIR"; else rm -rf "$DIR"; fi
}
trap cleanup EXIT
EMU_ARGS=(--cpu "$EMU_CPU" --rt-priority "$EMU_RT_PRIORITY" --spin-us "${EMU_SPIN_US:-30}" --drift-ppm 80 --clock-offset-s 1234
  --jitter-us 50 --seed 11 --report "$DIR/emu.json")
FAULTS=(--loss 0.01 --reorder 0.002)
if [ "$LINK" = pty ]; then
  FAULTS+=(--corrupt 0.002 --truncate 0.002 --wrong-version 0.002)
  "$BIN/steadytip" device-emulator --pty "${FAULTS[@]}" "${EMU_ARGS[@]}" > "$DIR/emu.out" &
  EMU=$!
  while ! [ -s "$DIR/emu.out" ]; do sleep 0.05; done
  SECTION="transport = \"serial\"
device = \"$(cut -d' ' -f2 < "$DIR/emu.out")\""
else
  "$BIN/steadytip" device-emulator --udp 127.0.0.1:47200 --bind 127.0.0.1:47201 "${FAULTS[@]}" \
    "${EMU_ARGS[@]}" > "$DIR/emu.out" &
  EMU=$!
  SECTION="udp_listen = \"127.0.0.1:47200\"
udp_device = \"127.0.0.1:47201\""
fi
# Both runs: the shipped placement and the shipped calibration of sensing and actuation
# (config/default.toml), so the only difference is the instrument.
common() {
  cat <<TOML
[run]
instance = "bridge-soak-$$-$1"
duration_s = $DUR
instrument = "$1"
chain_cpu = 1
logger_cpu = 0
handoff = true
realtime_priority = $RT_PRIORITY

[sensing]
calibration_file = "$ROOT/config/sim-calibration.toml"

[actuation]
hysteresis_file = "$ROOT/config/sim-actuator.toml"
TOML
}
{ common bridge; printf '\n[bridge]\n%s\nreport_file = "%s"\n' "$SECTION" "$DIR/bridge.json"; } > "$DIR/run.toml"
{ common sim; printf '\n[sim]\nseed = 1\nscenario = "hold"\n'; } > "$DIR/sim.toml"

echo "uptime: $(uptime)"
set +e
"$BIN/steadytip" run --config "$DIR/run.toml" --record "$DIR/run.mcap" --summary-json "$DIR/run.json" \
  --quiet 2> "$DIR/run.err"
RUN_RC=$?
set -e
kill -TERM "$EMU"; wait "$EMU" || true
EMU=
if [ -z "${SIM_TIP_UM:-}" ]; then
  echo "uptime: $(uptime)"
  "$BIN/steadytip" run --config "$DIR/sim.toml" --summary-json "$DIR/sim.json" --quiet \
    > "$DIR/sim.out" 2> "$DIR/sim.err" || true
fi
echo "uptime: $(uptime)"
"$BIN/steadytip" export "$DIR/run.mcap" --channel raw --csv "$DIR/raw.csv" > /dev/null
python3 - "$DIR" "$RUN_RC" "${SIM_TIP_UM:-}" <<'PY'
import csv, json, sys
d, run_rc, sim_given = sys.argv[1], int(sys.argv[2]), sys.argv[3]
b = json.load(open(f"{d}/bridge.json")); e = json.load(open(f"{d}/emu.json"))
s = json.load(open(f"{d}/run.json"))
lo, hi = b["first_seq"], b["last_seq"]
inr = lambda ks: sum(1 for k in ks if lo < e["first_seq"] + k < hi)
inj = inr(e["dropped"]) + inr(e["send_failed"]) + inr(e["send_cut"]) + inr(e["corrupted"]) + inr(e["truncated"]) + inr(e["wrong_version"])
c = e["clock"]; f = 1 + c["drift_ppm"] * 1e-6
errs = []
for i, r in enumerate(csv.DictReader(open(f"{d}/raw.csv"))):
    if i < 2000: continue
    k = int(r["seq"]) - e["first_seq"]
    errs.append(abs(int(r["t_sample_ns"]) - (c["mono0_ns"] + round(k * 500000 / f))))
errs.sort(); q = lambda p: errs[min(len(errs) - 1, int(p * len(errs)))] / 1e3
rx = b["rx"]
print(f"published {b['published']} samples; injected loss {inj} (drop {inr(e['dropped'])}, send-failed {inr(e['send_failed'])}, corrupt {inr(e['corrupted'])}, truncated {inr(e['truncated'])}, wrong version {inr(e['wrong_version'])}) + host drops {b['host_drops']} vs bridge lost {b['seq']['lost']}: {'EQUAL' if inj + b['host_drops'] == b['seq']['lost'] else 'DIFFERENT'}")
print(f"bridge rx: {rx['crc_errors']} CRC, {rx['truncated']} truncated, {rx['wrong_version']} wrong version, {rx['garbage_bytes']} garbage bytes; reordered {b['seq']['reordered']} (injected {inr(e['reordered'])}); undetected bad frames 0 by construction (every accepted frame passed CRC-32C)")
print(f"clock: |mapped - true sample time| p50 {q(0.5):.1f} µs p99 {q(0.99):.1f} µs max {q(1.0):.1f} µs; drift estimated {b['clock']['device_drift_ppm']:.2f} ppm (true {c['drift_ppm']})")
l = b["latency_us"]; r = e["round_trip_us"]
print(f"latency device sample -> command frame out (bridge): p50 {l['p50']:.1f} µs p99 {l['p99']:.1f} µs p99.9 {l['p999']:.1f} µs; device round trip p50 {r['p50']:.1f} µs p99 {r['p99']:.1f} µs")
print(f"run summary: deadline misses {s['deadline_misses']}, late samples {s['late_samples']}, safe-state commands {s['safe_state_commands']}, samples the log lost {s['logger_samples_lost']}; degraded: {'; '.join(s.get('degraded') or []) or 'no'}")
print(f"safe frames {b['safe_commands']}, late commands {b['late_commands']}, late samples {b['late_samples']}, stale refused {b.get('stale_refused', 0)}, motion limited {b.get('motion_limited', 0)} (+{b.get('rejoin_cuts', 0)} rejoining); tip error {e['tip_error_rms_um']:.2f} µm RMS over {e['commanded_samples']} commanded samples (hand {e['hand_error_rms_um']:.2f} µm)")
# The verdict. A miss is a command later than one period after its sample: the run summary's
# count (actuation's publish) or the bridge's (the frame out to the device), whichever is more.
n = max(1, b["published"])
misses = max(s["deadline_misses"], b["late_commands"])
if sim_given:
    sim_tip, sim_src = float(sim_given), "given"
else:
    try:
        sj = json.load(open(f"{d}/sim.json")); sim_tip, sim_src = sj["tip_error_rms_um"], "measured"
        print(f"simulator pipeline, same scenario, same placement: deadline misses {sj['deadline_misses']} ({100 * sj['deadline_misses'] / max(1, sj['samples'].get('command', 0)):.2f} %), tip error {sim_tip:.2f} µm RMS")
    except Exception as ex:
        sim_tip, sim_src = None, f"unavailable ({ex})"
tip = e["tip_error_rms_um"]
ok_miss = misses <= 0.01 * n
ok_tip = sim_tip is not None and e["commanded_samples"] > 0 and tip <= 1.5 * sim_tip
ok = ok_miss and ok_tip and run_rc == 0
sim_txt = f"{sim_tip:.2f} µm {sim_src}" if sim_tip is not None else sim_src
print(f"VERDICT {'PASS' if ok else 'FAIL'}: deadline misses {misses} of {n} = {100 * misses / n:.2f} % (≤ 1 %: {'yes' if ok_miss else 'NO'}; run summary {s['deadline_misses']}, bridge {b['late_commands']}); "
      f"tip error {tip:.2f} µm vs simulator {sim_txt}: ratio {tip / sim_tip if sim_tip else float('nan'):.2f} (≤ 1.5: {'yes' if ok_tip else 'NO'}); run exit {run_rc}")
sys.exit(0 if ok else 1)
PY

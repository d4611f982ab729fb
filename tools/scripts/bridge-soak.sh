#!/usr/bin/env bash
# The pipeline over the bridge and the device emulator for 60 s (or $1 s) on UDP or a pty
# ($2 = udp | pty), 1 % loss + 0.2 % reordering (+ 0.2 % each of corrupt, truncated and
# wrong-version frames on the pty), device clock 1234 s ahead and 80 ppm fast, 50 µs jitter.
# Prints the bridge's counters beside the emulator's injected faults, the clock error and the
# latency. Needs `cargo build --release --workspace` first.
set -euo pipefail
DUR=${1:-60}
LINK=${2:-udp}
BIN=${BIN:-$(cd "$(dirname "$0")/../.." && pwd)/target/release}
DIR=$(mktemp -d)
trap 'kill $EMU 2>/dev/null || true; rm -rf "$DIR"' EXIT
FAULTS=(--loss 0.01 --reorder 0.002)
if [ "$LINK" = pty ]; then
  FAULTS+=(--corrupt 0.002 --truncate 0.002 --wrong-version 0.002)
  "$BIN/steadytip" device-emulator --pty "${FAULTS[@]}" --drift-ppm 80 --clock-offset-s 1234 \
    --jitter-us 50 --seed 11 --report "$DIR/emu.json" > "$DIR/emu.out" &
  EMU=$!
  while ! [ -s "$DIR/emu.out" ]; do sleep 0.05; done
  SECTION="transport = \"serial\"
device = \"$(cut -d' ' -f2 < "$DIR/emu.out")\""
else
  "$BIN/steadytip" device-emulator --udp 127.0.0.1:47200 --bind 127.0.0.1:47201 "${FAULTS[@]}" \
    --drift-ppm 80 --clock-offset-s 1234 --jitter-us 50 --seed 11 --report "$DIR/emu.json" > "$DIR/emu.out" &
  EMU=$!
  SECTION="udp_listen = \"127.0.0.1:47200\"
udp_device = \"127.0.0.1:47201\""
fi
cat > "$DIR/run.toml" <<TOML
[run]
instance = "bridge-soak-$$"
duration_s = $DUR
instrument = "bridge"
chain_cpu = 1
logger_cpu = 0
handoff = true
[bridge]
$SECTION
report_file = "$DIR/bridge.json"
TOML
"$BIN/steadytip" run --config "$DIR/run.toml" --record "$DIR/run.mcap" --quiet 2> "$DIR/run.err" | tail -n +1
kill -TERM $EMU; wait $EMU || true
"$BIN/steadytip" export "$DIR/run.mcap" --channel raw --csv "$DIR/raw.csv" > /dev/null
python3 - "$DIR" <<'PY'
import csv, json, sys
d = sys.argv[1]
b = json.load(open(f"{d}/bridge.json")); e = json.load(open(f"{d}/emu.json"))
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
print(f"safe frames {b['safe_commands']}, late commands {b['late_commands']}, late samples {b['late_samples']}; tip error {e['tip_error_rms_um']:.2f} µm RMS (hand {e['hand_error_rms_um']:.2f} µm)")
PY

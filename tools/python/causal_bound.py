#!/usr/bin/env python3
"""The ceiling of causal linear tremor estimation in a recorded closed-loop run.

Reads a log of `steadytip run ... --record LOG.mcap` (official `mcap` reader, JSON messages)
and fits, on the run itself (an oracle: it knows the answer), the best fixed causal FIR from
the null tip the tremor stage saw (`state.null_tip_pos_m`, what the pipeline estimated) to the
true tremor `d` seconds later (`truth.tremor_m`): per axis, 63 taps 4 ms apart (252 ms of
history), each tap the change since the newest sample so that the filter ignores position.
The same fit on the true null tip (`truth.null_tip_pos_m`) shows what sensing noise costs.

A controller that cancels a tremor estimate can reduce the tip error (against the
uncompensated hand) by at most what its estimate removes; no fixed causal linear estimator
removes more than this fit on the run's own data, so the printed figure bounds them, at the
tremor stage's own prediction horizon (`intent.prediction_horizon_ns`). An adaptive
(time-varying) filter is not bound by it, but must beat a filter fitted to the answer.

Usage: causal_bound.py LOG.mcap [--warmup-s 3] [--json]
"""

import argparse
import json
import sys

import numpy as np
from mcap.reader import make_reader

TAPS = 63
TAP_SPACING = 8  # samples at 2 kHz: 4 ms, the AWF's spacing


def load(path):
    est, true_null, tremor, horizons = {}, {}, {}, []
    with open(path, "rb") as f:
        for _, ch, msg in make_reader(f).iter_messages(topics=["state", "truth", "intent"]):
            d = json.loads(msg.data)
            seq = d["header"]["seq"]
            if ch.topic == "state":
                est[seq] = d["null_tip_pos_m"]
            elif ch.topic == "truth":
                tremor[seq] = d["tremor_m"]
                true_null[seq] = d["null_tip_pos_m"]
            else:
                horizons.append(d["prediction_horizon_ns"])
    n = 0
    while n in est and n in tremor:
        n += 1
    if n == 0 or not horizons:
        raise SystemExit(f"{path}: no state, truth and intent samples from seq 0 (a sim run?)")
    to = lambda m: np.array([m[k] for k in range(n)])  # noqa: E731
    return to(est), to(true_null), to(tremor), float(np.median(horizons))


def reduction_pct(x, tremor, d, first):
    """% of the tremor RMS (3-D) the in-sample least-squares FIR removes, predicting d ahead."""
    k = np.arange(max(first, TAPS * TAP_SPACING), len(x) - d)
    if len(k) < 10 * TAPS:
        raise SystemExit(f"too few samples to fit {TAPS} taps: {len(k)}")
    err, ref = [], []
    for ax in range(3):
        a = np.stack([x[k - j * TAP_SPACING, ax] - x[k, ax] for j in range(1, TAPS + 1)], 1)
        y = tremor[k + d, ax]
        w, *_ = np.linalg.lstsq(a, y, rcond=None)
        err.append(y - a @ w)
        ref.append(y)
    e, r = np.array(err), np.array(ref)
    return 100.0 * (1.0 - np.sqrt((e**2).sum(0).mean() / (r**2).sum(0).mean()))


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("log")
    p.add_argument("--warmup-s", type=float, default=3.0)
    p.add_argument("--json", action="store_true")
    a = p.parse_args()
    try:
        est, true_null, tremor, horizon_ns = load(a.log)
    except OSError as e:
        raise SystemExit(f"{a.log}: {e.strerror}")
    except Exception as e:  # the mcap reader's own errors: not an MCAP log, or truncated
        raise SystemExit(f"{a.log}: not a readable MCAP log of a run ({type(e).__name__}: {e})")
    first = int(a.warmup_s * 2000)
    d = int(round(horizon_ns / 500_000))
    rows = []
    for dd in sorted({0, d, 2 * d}):
        rows.append(
            {
                "horizon_ms": dd / 2.0,
                "bound_estimated_null_tip_pct": reduction_pct(est, tremor, dd, first),
                "bound_true_null_tip_pct": reduction_pct(true_null, tremor, dd, first),
            }
        )
    out = {"log": a.log, "samples": len(est), "stage_horizon_ms": d / 2.0, "rows": rows}
    if a.json:
        print(json.dumps(out))
        return
    print(f"{a.log}: {len(est)} samples; the tremor stage predicts {d / 2.0} ms ahead")
    print("horizon ms | best fixed causal FIR on the estimated null tip | on the true null tip")
    for r in rows:
        print(
            f"{r['horizon_ms']:10.1f} | {r['bound_estimated_null_tip_pct']:46.1f} % | "
            f"{r['bound_true_null_tip_pct']:.1f} %"
        )


if __name__ == "__main__":
    sys.exit(main())

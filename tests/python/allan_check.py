#!/usr/bin/env python3
"""`steadytip allan` against Python `allantools.oadev(..., data_type='freq', taus=same)`.

For each series (the static MPU6050 gyro and accelerometer logs, and synthetic white noise and
random walk written to a CSV here) it runs our binary with --json, then allantools on the same
values at the same rate and the τ our tool used, and compares point by point.

Usage: allan_check.py [--bin PATH/steadytip] [--tol 0.02]
Exit 0 if every point agrees within --tol (relative); 1 otherwise; 77 if numpy or allantools
is missing (pip install numpy allantools).
"""
import argparse
import gzip
import json
import os
import subprocess
import sys
import tempfile

try:
    import numpy as np
    import allantools
except ImportError as e:  # pragma: no cover
    print(f"SKIP: python package missing ({e}); pip install numpy allantools", file=sys.stderr)
    sys.exit(77)

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, "..", ".."))
sys.path.insert(0, HERE)
from ahrs_compare import data_dir  # noqa: E402  (same data-folder lookup)


def steadytip_adev(binary, path, channels, scale=1.0):
    cmd = [binary, "allan", path, "--json", "--scale", repr(scale)]
    for c in channels:
        cmd += ["--channel", c]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited {r.returncode}: {r.stderr}")
    return json.loads(r.stdout)


def compare(name, values, result, tol):
    taus = np.array([p["tau_s"] for p in result["points"]])
    adev = np.array([p["adev"] for p in result["points"]])
    t2, ad2, _, _ = allantools.oadev(values, rate=result["rate_hz"], data_type="freq", taus=taus)
    if len(t2) != len(taus) or np.max(np.abs(t2 / taus - 1)) > 1e-9:
        print(f"FAIL {name}: allantools used taus {t2}, steadytip_adev {taus}")
        return False
    rel = np.abs(adev / ad2 - 1.0)
    worst = float(rel.max())
    ok = worst <= tol
    print(f"{'ok  ' if ok else 'FAIL'} {name:<28} {len(taus):>3} taus "
          f"{taus[0]:.3g}..{taus[-1]:.3g} s  max |steadytip_adev/allantools - 1| = {worst * 100:.2e} %")
    return ok


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default=os.path.join(ROOT, "target", "release", "steadytip"))
    ap.add_argument("--tol", type=float, default=0.02)
    args = ap.parse_args()
    ok = True

    mpu = os.path.join(data_dir(), "imu-static-mpu6050",
                       "unmoved-with-x-pointing-forward-10min_mpu6050.csv.gz")
    with gzip.open(mpu, "rt") as f:
        d = np.genfromtxt(f, delimiter=",", names=True)
    d2r = np.pi / 180.0
    for col, scale in [("gx_dps", d2r), ("gy_dps", d2r), ("gz_dps", d2r), ("ax_g", 9.80665),
                       ("az_g", 9.80665)]:
        res = steadytip_adev(args.bin, mpu, [col], scale)[0]
        ok &= compare(f"MPU6050 {col}", d[col] * scale, res, args.tol)

    rng = np.random.default_rng(42)
    n = 100_000
    white = rng.normal(0.0, 0.01, n)
    walk = np.cumsum(rng.normal(0.0, 1e-4, n))
    # Bursty stamps like the MPU6050 log (bursts of 10 samples 2 ms apart every 0.1 s):
    # with the default index time base the rate is (n-1)/span and the values are untouched.
    t = (np.arange(n) // 10) * 0.1 + (np.arange(n) % 10) * 0.002
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "synthetic.csv")
        np.savetxt(path, np.column_stack([t, white, walk]), delimiter=",",
                   header="t_s,white,walk", comments="", fmt="%.17g")
        for res in steadytip_adev(args.bin, path, ["white", "walk"]):
            ok &= compare(f"synthetic {res['channel']} (bursty t)", {"white": white, "walk": walk}[res["channel"]], res, args.tol)
            expected_rate = (n - 1) / (t[-1] - t[0])
            if abs(res["rate_hz"] / expected_rate - 1) > 1e-12:
                print(f"FAIL rate {res['rate_hz']} vs {expected_rate}")
                ok = False
    print("OK" if ok else "FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Orientation on the real RepoIMU recording vs its Vicon quaternions: steadytip's quaternion
Kalman filter (`steadytip estimate`) side by side with Python `ahrs`'s EKF, Madgwick and Mahony,
all run here on the same file in the same run.

Scoring (the same for every filter): the Vicon world and the filter's world differ by a
constant rotation A. It is estimated ONCE per filter from the static first 3 s as the mean
(principal eigenvector) of q_vicon ⊗ q_est*, then the error of sample k is the angle of
q_vicon[k]* ⊗ A ⊗ q_est[k]. RMS and max over the whole file.

`ahrs` is run with its defaults; its EKF expects the gravity direction, so its accelerometer
input is negated.

Usage: ahrs_compare.py [--bin PATH/steadytip] [--data repoIMU.csv] [--assert-better]
Exit 0 on success; 1 if --assert-better and steadytip's QKF is not below Mahony's RMS (or any check
fails); 77 if python packages are missing (numpy, ahrs).
Data: Szczęsna et al. 2016 RepoIMU, via Mayitzin/ahrs tests/repoIMU.csv (MIT).
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile

try:
    import numpy as np
    from ahrs.filters import EKF, Madgwick, Mahony
except ImportError as e:  # pragma: no cover
    print(f"SKIP: python package missing ({e}); pip install numpy ahrs", file=sys.stderr)
    sys.exit(77)

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.abspath(os.path.join(HERE, "..", ".."))


def data_dir():
    """The read-only data folder beside the project root (`../shared/data`); from a git
    worktree nested deeper, the first ancestor that has one. STEADYTIP_DATA overrides."""
    if os.environ.get("STEADYTIP_DATA"):
        return os.environ["STEADYTIP_DATA"]
    d = os.path.dirname(ROOT)
    while True:
        cand = os.path.join(d, "shared", "data")
        if os.path.isfile(os.path.join(cand, "README.md")):
            return cand
        parent = os.path.dirname(d)
        if parent == d:
            return os.path.join(os.path.dirname(ROOT), "shared", "data")
        d = parent


DEFAULT_DATA = os.path.join(data_dir(), "imu-repoimu-vicon", "repoIMU.csv")
STATIC_S = 3.0


def qmul(a, b):
    w1, x1, y1, z1 = a.T
    w2, x2, y2, z2 = b.T
    return np.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
                     w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2], axis=1)


def conj(q):
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def angle_errors_deg(t, q_vicon, q_est):
    """Per-sample angle error after one constant world rotation fitted on the static start."""
    static = t < t[0] + STATIC_S
    d = qmul(q_vicon[static], conj(q_est[static]))
    # Mean rotation of the static samples: principal eigenvector of Σ d dᵀ (sign-free).
    _, vecs = np.linalg.eigh(d.T @ d)
    a = vecs[:, -1]
    e = qmul(conj(q_vicon), qmul(np.tile(a, (len(q_est), 1)), q_est))
    return 2.0 * np.degrees(np.arccos(np.clip(np.abs(e[:, 0]), 0.0, 1.0)))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--bin", default=os.path.join(ROOT, "target", "release", "steadytip"))
    ap.add_argument("--data", default=DEFAULT_DATA)
    ap.add_argument("--assert-better", action="store_true",
                    help="exit 1 unless steadytip's QKF has a lower RMS than every ahrs filter's")
    ap.add_argument("--json", help="also write the figures here")
    args = ap.parse_args()

    d = np.genfromtxt(args.data, delimiter=";", skip_header=2)
    d = d[:, :14]
    t, q_vicon = d[:, 0], d[:, 1:5]
    acc, gyr, mag = d[:, 5:8], d[:, 8:11], d[:, 11:14]
    rate_hz = 1.0 / np.median(np.diff(t))

    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "q.csv")
        r = subprocess.run([args.bin, "estimate", "--imu-csv", args.data,
                            "--format", "repoimu", "--out", out],
                           capture_output=True, text=True)
        if r.returncode != 0:
            print(f"FAIL: steadytip estimate exited {r.returncode}: {r.stderr}", file=sys.stderr)
            return 1
        est = np.genfromtxt(out, delimiter=",", names=True)
    if list(est.dtype.names) != ["t", "qw", "qx", "qy", "qz"]:
        print(f"FAIL: header is {est.dtype.names}", file=sys.stderr)
        return 1
    if len(est) != len(t) or np.max(np.abs(est["t"] - t)) > 1e-9:
        print("FAIL: output time stamps do not match the input", file=sys.stderr)
        return 1
    q_est = np.stack([est["qw"], est["qx"], est["qy"], est["qz"]], axis=1)

    filters = {
        "steadytip QKF": q_est,
        "ahrs EKF": EKF(gyr=gyr, acc=-acc, mag=mag, frequency=rate_hz).Q,
        "ahrs Madgwick": Madgwick(gyr=gyr, acc=acc, mag=mag, frequency=rate_hz).Q,
        "ahrs Mahony": Mahony(gyr=gyr, acc=acc, mag=mag, frequency=rate_hz).Q,
    }
    res = {}
    print(f"RepoIMU {os.path.basename(args.data)}: {len(t)} samples, {t[-1] - t[0]:.1f} s at "
          f"{rate_hz:.1f} Hz; world alignment from the first {STATIC_S:.0f} s")
    print(f"{'filter':<15} {'RMS (deg)':>10} {'max (deg)':>10}")
    for name, q in filters.items():
        e = angle_errors_deg(t, q_vicon, q)
        res[name] = {"rms_deg": float(np.sqrt(np.mean(e ** 2))), "max_deg": float(e.max())}
        print(f"{name:<15} {res[name]['rms_deg']:>10.3f} {res[name]['max_deg']:>10.3f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(res, f, indent=2)
    if args.assert_better:
        est_rms = res["steadytip QKF"]["rms_deg"]
        worse = [n for n in res if n != "steadytip QKF" and res[n]["rms_deg"] <= est_rms]
        if worse:
            print(f"FAIL: steadytip QKF {est_rms:.3f} deg RMS is not below {', '.join(worse)}",
                  file=sys.stderr)
            return 1
        print(f"OK: steadytip QKF {est_rms:.3f} deg RMS is below every ahrs filter in this run")
    return 0


if __name__ == "__main__":
    sys.exit(main())

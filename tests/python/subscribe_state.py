"""Outside client: subscribe to `<instance>/state` of a running steadytip pipeline with the
official iceoryx2 Python binding and decode it from the layout in docs/contract.md alone.

Usage: python3 subscribe_state.py INSTANCE N_SAMPLES TIMEOUT_S
Prints one JSON object: how many samples were read, whether seq was contiguous, and the
decoded values the integration test checks against physics.
"""

import ctypes
import json
import math
import sys
import time

import iceoryx2 as iox2


class Header(ctypes.Structure):
    _fields_ = [
        ("seq", ctypes.c_uint64),
        ("t_sample_ns", ctypes.c_uint64),
        ("t_pub_ns", ctypes.c_uint64 * 5),
        ("flags", ctypes.c_uint32),
        ("reserved", ctypes.c_uint32),
    ]


V3 = ctypes.c_double * 3


class StateSample(ctypes.Structure):
    _fields_ = [
        ("header", Header),
        ("tip_pos_m", V3),
        ("tip_vel_mps", V3),
        ("tip_acc_mps2", V3),
        ("null_tip_pos_m", V3),
        ("null_tip_vel_mps", V3),
        ("null_tip_acc_mps2", V3),
        ("handle_pos_m", V3),
        ("handle_quat", ctypes.c_double * 4),
        ("handle_rate_rad_s", V3),
        ("imu_quat", ctypes.c_double * 4),
        ("imu_rate_rad_s", V3),
        ("imu_tip_disp_m", V3),
        ("imu_seq", ctypes.c_uint64),
    ]

    @staticmethod
    def type_name() -> str:
        return "steadytip.StateSample"


def main() -> None:
    instance, want, timeout_s = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
    assert ctypes.sizeof(StateSample) == 376, ctypes.sizeof(StateSample)
    iox2.set_log_level(iox2.LogLevel.Error)
    node = iox2.NodeBuilder.new().create(iox2.ServiceType.Ipc)
    deadline = time.monotonic() + timeout_s
    service = None
    while service is None:
        try:
            service = (
                node.service_builder(iox2.ServiceName.new(f"{instance}/state"))
                .publish_subscribe(StateSample)
                .open()
            )
        except Exception as e:  # the pipeline may not be up yet
            if time.monotonic() > deadline:
                print(json.dumps({"error": f"open failed: {e!r}"}))
                sys.exit(1)
            time.sleep(0.05)
    sub = service.subscriber_builder().create()
    rows = []
    while len(rows) < want and time.monotonic() < deadline:
        sample = sub.receive()
        if sample is None:
            time.sleep(0.002)
            continue
        s = sample.payload().contents
        rows.append(
            {
                "seq": s.header.seq,
                "t_sample_ns": s.header.t_sample_ns,
                "t_pub_ns": list(s.header.t_pub_ns),
                "quat_norm": math.sqrt(sum(q * q for q in s.handle_quat)),
                "handle_pos_m": list(s.handle_pos_m),
                "null_tip_pos_m": list(s.null_tip_pos_m),
                "tip_pos_m": list(s.tip_pos_m),
                "imu_seq": s.imu_seq,
            }
        )
    seqs = [r["seq"] for r in rows]
    print(
        json.dumps(
            {
                "count": len(rows),
                "contiguous": all(b == a + 1 for a, b in zip(seqs, seqs[1:])),
                "first": rows[0] if rows else None,
                "last": rows[-1] if rows else None,
                "max_quat_norm_error": max((abs(r["quat_norm"] - 1) for r in rows), default=None),
                "max_tip_m": max((max(abs(v) for v in r["tip_pos_m"]) for r in rows), default=None),
                # The last field, at the end of the payload: the inertial fields are those of the
                # previous sample (u64::MAX before the chain's first).
                "imu_seq_is_previous": all(
                    r["imu_seq"] == r["seq"] - 1 or (r["seq"] == 0 and r["imu_seq"] == 2**64 - 1)
                    for r in rows
                ),
                "stamps_ordered": all(
                    r["t_sample_ns"] <= r["t_pub_ns"][0] <= r["t_pub_ns"][1] <= r["t_pub_ns"][2]
                    for r in rows
                ),
            }
        )
    )


if __name__ == "__main__":
    main()

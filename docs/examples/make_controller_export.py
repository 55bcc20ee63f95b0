"""Writes docs/examples/controller_export.csv: 1.5 s of the `realistic` demo's simulated log
(t = 0 … 1.5 s: the 0.5 s at rest that the estimators' static start needs, then the first
second of the square path) as a typical controller trace
export would hold it — ';'-separated with decimal commas, time in µs, joint-side angles in
degrees with a homing offset on J2 and J3 counted the other way, motor currents in A, the
tool accelerometer in g with its y axis flipped. docs/examples/controller_export.yaml maps it
back; tests/test_logs_csv.py checks that it does.

    python docs/examples/make_controller_export.py LOG.npz   # LOG.npz from `simulate`
"""

import sys
from pathlib import Path

import numpy as np

from drake_jointest.logs.csv_import import gear_ratios
from drake_jointest.logs.format import load_log

G0 = 9.80665
OFFSET_DEG = np.array([0.0, 90.0, 0.0, 0.0, 0.0, 0.0])
SIGN = np.array([1.0, 1.0, -1.0, 1.0, 1.0, 1.0])
TORQUE_CONSTANT = np.array([0.9, 0.9, 0.6, 0.35, 0.35, 0.3])  # N m / A
ACCEL_SIGN = np.array([1.0, -1.0, 1.0])


def main(log_path: str) -> None:
    log = load_log(log_path, allow_gaps=True, allow_nonfinite=True)
    rows = log.t <= 1.5 + 1e-9
    N = gear_ratios(log.meta.get("model", "fanuc_m16ib20"))
    t_us = np.rint((log.t[rows] - log.t[rows][0]) * 1e6) + 1_000_000
    q_deg = SIGN * np.degrees(log.channel("motor_position")[rows] / N) + OFFSET_DEG
    current = log.channel("motor_torque")[rows] / TORQUE_CONSTANT
    accel_g = ACCEL_SIGN * log.channel("ee_accel")[rows] / G0
    header = (["timestamp_us"] + [f"J{j}_pos_deg" for j in range(1, 7)]
              + [f"J{j}_cur_A" for j in range(1, 7)] + ["acc_x_g", "acc_y_g", "acc_z_g"])
    lines = [";".join(header)]
    for k in range(t_us.size):
        cells = [f"{t_us[k]:.0f}"] + [f"{x:.9g}" for x in (*q_deg[k], *current[k], *accel_g[k])]
        lines.append(";".join(cell.replace(".", ",") for cell in cells))
    out = Path(__file__).with_name("controller_export.csv")
    out.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main(sys.argv[1])

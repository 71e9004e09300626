"""Regenerate ``mpcc_qps.npz``: QPs recorded from the MPCC on a 300 m-radius arc with the
dual-track plant (starts 0.5 m and 2.5 m off-centre; the second violates the lane slab, so slacks are
exercised).

Run ``python tests/data/make_mpcc_qps.py`` from the repository root.
"""

from pathlib import Path

import numpy as np

from platoonmpc.mpc.controller import Context, MpccController
from platoonmpc.mpc.settings import default_config
from platoonmpc.road.centerline import Centerline
from platoonmpc.vehicle import PAPER_CAR
from platoonmpc.vehicle.plant import DualTrackPlant


def record(y0, steps, out):
    """Append the QPs of ``steps`` of a closed loop started ``y0`` [m] off the centre."""
    th = np.linspace(0, np.pi, 80)
    ref = Centerline(np.c_[300 * np.sin(th), 300 * (1 - np.cos(th))], left_width=1.8, right_width=1.8)
    cfg = default_config(qp={"backend": "hpipm"})  # records the sparse OcpQp
    ctrl = MpccController(PAPER_CAR, cfg)
    plant = DualTrackPlant()
    plant.reset([0, y0, 0, 25.0, 0, 0])
    k_rec = int(out.get("count", 0))
    for k in range(max(steps) + 1):
        s_ref = 25.0 * cfg.Ts * (k + 1 + np.arange(cfg.N + 1))
        res = ctrl.step(plant.state, k * cfg.Ts, Context(reference=ref, s_ref=s_ref))
        if k in steps:
            out.update({f"{k_rec}_{key}": v for key, v in ctrl.last_qp.copy().to_npz().items()})
            k_rec += 1
        plant.step(res.command, cfg.Ts)
    out["count"] = k_rec


def main():
    out = {}
    record(0.5, (0, 1, 5, 20, 60), out)
    record(2.5, (0, 3), out)  # outside the lane slab: soft rows active
    np.savez_compressed(Path(__file__).with_name("mpcc_qps.npz"), **out)


if __name__ == "__main__":
    main()

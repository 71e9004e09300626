"""Crossing the lap line of a closed road: progress stays continuous, tracking stays good."""

import numpy as np

from platoonmpc.mpc.controller import Context, MpccController
from platoonmpc.mpc.settings import default_config
from platoonmpc.road import load_road
from platoonmpc.vehicle import PAPER_CAR
from platoonmpc.vehicle.plant import NominalPlant


def test_progress_unwraps_across_lap_line():
    road = load_road("circle")
    ref = road.lane_reference(0)
    L, v, Ts = ref.length, 15.0, 0.1
    s_start = L - 30.0
    fr = ref.frame(np.array([s_start]))
    plant = NominalPlant(PAPER_CAR)
    # start on the lane centre with the steady-state yaw rate of the circle
    plant.reset([fr.xy[0, 0], fr.xy[0, 1], fr.heading[0], v, 0.0, v * fr.kappa[0]])
    ctrl = MpccController(PAPER_CAR, default_config())
    s_log, ec_log = [], []
    s_pt = s_start
    for k in range(60):  # 6 s = 90 m: crosses s = L after ≈ 2 s
        ctx = Context(reference=ref, s_ref=s_pt + v * Ts * np.arange(ctrl.cfg.N + 1))
        res = ctrl.step(plant.state, k * Ts, ctx)
        plant.step(res.command, Ts)
        s_log.append(res.s0)
        ec_log.append(res.e_c)
        s_pt += v * Ts
    s_log = np.array(s_log)
    ds = np.diff(s_log)
    # progress increases by ≈ v Ts every step, also across the lap line (no jump of -L)
    assert s_log[-1] > L + 40.0
    np.testing.assert_allclose(ds, v * Ts, atol=0.2)
    assert np.max(np.abs(ec_log)) < 0.2

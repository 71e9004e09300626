"""A step in phases (``step_phases``, ``run_lockstep``) is the step, bit for bit."""

import time

import numpy as np

from platoonmpc.mpc import Context, MpccController, default_config
from platoonmpc.mpc.horizon import run_lockstep, run_phases
from platoonmpc.road.centerline import Centerline
from platoonmpc.vehicle import PAPER_CAR
from platoonmpc.vehicle.plant import NominalPlant

CFG = default_config()
ROAD = Centerline(np.c_[np.linspace(0, 3000, 60), 40 * np.sin(np.linspace(0, 6, 60))],
                  left_width=1.8, right_width=1.8)
STARTS = ([0.0, 0.6, 0.0, 22.0, 0.0, 0.0], [60.0, -0.4, 0.1, 18.0, 0.0, 0.0],
          [120.0, 0.2, 0.05, 25.0, 0.0, 0.0])


def _loops(lockstep: bool, group: int = 2, steps: int = 25):
    """Three cars, each on its plant behind a virtual point; the stepped results."""
    ctrls = [MpccController(PAPER_CAR, CFG) for _ in STARTS]
    plants = [NominalPlant(PAPER_CAR) for _ in STARTS]
    for p, x in zip(plants, STARTS):
        p.reset(x)
    out = []
    for k in range(steps):
        t = k * CFG.Ts
        ctxs = [Context(ROAD, 10.0 * i + 20.0 * (t + CFG.Ts * np.arange(CFG.N + 1)),
                        front_s=None if i == 0 else np.full(CFG.N + 1, 1e4))
                for i in range(len(ctrls))]
        if lockstep:
            res = run_lockstep([c.step_phases(p.state, t, x)
                                for c, p, x in zip(ctrls, plants, ctxs)], group=group)
        else:
            res = [c.step(p.state, t, x) for c, p, x in zip(ctrls, plants, ctxs)]
        for p, r in zip(plants, res):
            p.step(r.command, CFG.Ts)
        out.append(res)
    return out


def test_lockstep_phases_equal_steps_one_after_the_other():
    ref = _loops(False)
    for group in (1, 2, 3):
        got = _loops(True, group=group)
        for a_step, b_step in zip(ref, got):
            for a, b in zip(a_step, b_step):
                assert np.array_equal(a.command, b.command)
                assert np.array_equal(a.x_pred, b.x_pred)
                assert np.array_equal(a.u_pred, b.u_pred)
                assert np.array_equal(a.slack, b.slack)
                assert (a.s0, a.e_c, a.e_l, a.qp_status) == (b.s0, b.e_c, b.e_l, b.qp_status)
                assert a.timings["qp_iter"] == b.timings["qp_iter"]


def test_step_ms_counts_only_the_own_phases():
    """While another controller runs between its phases, a step's step_ms stays its own."""
    ctrl = MpccController(PAPER_CAR, CFG)
    plant = NominalPlant(PAPER_CAR)
    plant.reset(STARTS[0])
    ctx = Context(ROAD, 20.0 * CFG.Ts * np.arange(CFG.N + 1))
    run_phases(ctrl.step_phases(plant.state, 0.0, ctx))  # the first step builds the plan
    gen = ctrl.step_phases(plant.state, 0.1, ctx)
    t0 = time.perf_counter()
    phases = 0
    while True:
        try:
            next(gen)
            phases += 1
            busy = time.perf_counter() + 0.02  # 20 ms of someone else's work
            while time.perf_counter() < busy:
                pass
        except StopIteration as done:
            res = done.value
            break
    wall_ms = 1e3 * (time.perf_counter() - t0)
    assert phases == 2 * CFG.sqp_passes
    assert wall_ms > 20.0 * phases
    assert res.timings["step_ms"] < wall_ms - 20.0 * phases + 1.0


def test_a_controller_with_its_own_step_runs_it_whole():
    class Counting(MpccController):
        calls = 0

        def step(self, state6, t, ctx):
            Counting.calls += 1
            return super().step(state6, t, ctx)

    ctrl = Counting(PAPER_CAR, CFG)
    ctx = Context(ROAD, 20.0 * CFG.Ts * np.arange(CFG.N + 1))
    res = run_lockstep([ctrl.step_phases(np.array(STARTS[0]), 0.0, ctx)])[0]
    assert Counting.calls == 1 and res.qp_status == 0

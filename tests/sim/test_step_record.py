"""StepRecord.of (positional, for speed) puts every field of a car step where the
keyword construction would."""

from types import SimpleNamespace

import numpy as np
import pytest

from platoonmpc.sim.simulator import TIMING_KEYS, StepRecord


@pytest.mark.parametrize("gp_on", [False, True])
@pytest.mark.parametrize("sent", [False, True])
def test_of_fills_the_fields_by_name(gp_on, sent):
    lane, gap = (np.array([0.1, 0.4, 0.2]), np.array([0.3, 0.5, 0.7])) if gp_on else (None, None)
    timings = {k: float(i) + 0.5 for i, k in enumerate(TIMING_KEYS)} | {"other_ms": 9.0}
    res = SimpleNamespace(u=[0.1, -0.02, 21.0], s0=12.5, e_c=-0.3, e_l=0.01, slack_max=0.2,
                          qp_status=np.int64(2), fallback="shifted", lane_margin=lane,
                          gap_margin=gap, timings=timings)
    out = SimpleNamespace(result=res, command=[0.1, -0.02], s_ref=13.0, v_ref=20.0,
                          front_s=40.0, front_sigma=0.7, neighbours_heard=3, regime=np.int8(1),
                          gap=11.0, est_ms=0.25, x_hat=np.arange(6.0),
                          message=object() if sent else None)
    rec = StepRecord.of(out)
    want = StepRecord(
        command=np.array([0.1, -0.02]), u=np.array([0.1, -0.02, 21.0]), s0=12.5, e_c=-0.3,
        e_l=0.01, s_ref=13.0, v_ref=20.0, slack_max=0.2, qp_status=2, fallback=1,
        tight_lane_max_m=0.4 if gp_on else 0.0, tight_gap_max_m=0.7 if gp_on else 0.0,
        front_s=40.0, front_sigma=0.7, heard=3, regime=1, gap=11.0, est_ms=0.25,
        timings={k: timings[k] for k in TIMING_KEYS}, x_hat=out.x_hat, lane_margin=lane,
        gap_margin=gap, broadcast=sent)
    for name in StepRecord._fields:
        a, b = getattr(rec, name), getattr(want, name)
        if isinstance(b, np.ndarray):
            assert isinstance(a, np.ndarray) and a.dtype == np.float64 and np.array_equal(a, b), name
        else:
            assert a == b and type(a) is type(b), name

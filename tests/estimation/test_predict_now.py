"""PredecessorEstimator.predict_now: node 0 of predict_horizon, bit for bit."""

import numpy as np

from platoonmpc.estimation import PredecessorConfig, PredecessorEstimator, RadarConfig, RadarReturn


def test_predict_now_is_node_0_of_the_horizon():
    rng = np.random.default_rng(5)
    for preview in (True, False):
        kf = PredecessorEstimator(PredecessorConfig(braking_preview=preview), RadarConfig(),
                                  ego_length_m=4.75)
        t, s, v = 0.0, 100.0, 20.0
        for k in range(300):
            t += 0.1
            v = max(v + rng.normal(0.0, 1.5) - (3.0 if 100 <= k < 150 else 0.0), 0.0)
            s += v * 0.1
            ret = None if k % 7 == 3 else RadarReturn(20.0 + rng.normal(0, 0.2),
                                                       rng.normal(0, 2.0), 0.0)
            kf.step(t, s, v, ret)
            s_h, sig_h = kf.predict_horizon(1, 0.1)
            s_0, sig_0 = kf.predict_now()
            assert np.float64(s_0).tobytes() == s_h[0].tobytes()
            assert np.float64(sig_0).tobytes() == sig_h[0].tobytes()
            assert kf.predict_horizon(21, 0.1)[0][0] == s_0

"""The plant's native period call (vehicle/plant.py, _NativePeriod) against the compiled
period called through Buffered: the same trajectories bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from platoonmpc.codegen import Buffered
from platoonmpc.vehicle.plant import DualTrackPlant, _NativePeriod, period_integrator
from platoonmpc.vehicle.plant_params import PlantNoise, PlantParams


def buffered(plant: DualTrackPlant) -> DualTrackPlant:
    """``plant`` made to call its period through Buffered for every step length."""
    plant._period_call = lambda n: Buffered(period_integrator(plant.params, n))
    return plant


@pytest.mark.parametrize("case", ["calm", "noisy", "windy", "light"])
def test_native_period_equals_the_buffered_call(case):
    if _NativePeriod.make(PlantParams(), 22) is None:
        pytest.skip("no compiled period or no Python headers")
    kw = {"noisy": dict(noise=PlantNoise(process_std=(0.05, 0.05, 0.01))),
          "windy": dict(disturbance={"wind": {"speed_mps": 8.0, "direction_deg": 100.0,
                                              "turbulence_std_mps": 1.5}}),
          "light": dict(params=PlantParams().replace(m=900.0, Iz=1500.0))}.get(case, {})
    a, b = DualTrackPlant(seed=4, **kw), buffered(DualTrackPlant(seed=4, **kw))
    rng = np.random.default_rng(2)
    for plant in (a, b):
        plant.reset([1.0, -2.0, 0.3, 15.0, 0.0, 0.0])
    for k in range(120):
        u = np.array([rng.uniform(-1.2, 1.2), rng.normal(0.0, 0.05)])
        dt = float(rng.choice([0.1, 0.1, 0.05, 0.013, 0.2]))
        if k % 7 == 0:
            u = u.tolist()  # other input types take the checked path
        xa, xb = a.step(u, dt), b.step(u, dt)
        assert xa.tobytes() == xb.tobytes(), (case, k)
        assert a.internal_state.tobytes() == b.internal_state.tobytes()
        assert a.disturbance_input.tobytes() == b.disturbance_input.tobytes()
    assert all(isinstance(c, _NativePeriod) for c in a._period.values())
    assert not any(isinstance(c, _NativePeriod) for c in b._period.values())


def test_state_stays_a_copy_and_steps_do_not_alias():
    p = DualTrackPlant(seed=1)
    p.reset([0.0, 0.0, 0.0, 10.0, 0.0, 0.0])
    s0, z0 = p.state, p.internal_state
    x1 = p.step(np.array([0.2, 0.0]), 0.1)
    x2 = p.step(np.array([0.2, 0.0]), 0.1)
    assert s0[0] == 0.0 and z0[0] == 0.0 and x1[0] < x2[0]
    x2[0] = -99.0
    assert p.state[0] != -99.0

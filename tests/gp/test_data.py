"""Residual datasets: definitions of z and y (eqs. 3–4), excitation coverage, files."""

import numpy as np
import pytest

from platoonmpc.gp.data import B_D, ResidualDataset, nominal_fingerprint
from platoonmpc.gp.excitation import ExcitationConfig, collect
from platoonmpc.gp.files import GPDataError
from platoonmpc.vehicle import PAPER_CAR, DualTrackPlant, NominalModel, NominalPlant

MODEL = NominalModel(PAPER_CAR, Ts=0.1)


@pytest.fixture(scope="module")
def excitation():
    cfg = ExcitationConfig(duration_s=300.0, episode_s=30.0)
    return collect(lambda s: DualTrackPlant(seed=s), MODEL, cfg, seed=4, metadata={"plant": "dt"})


def test_residual_is_plant_minus_nominal_on_velocities():
    rng = np.random.default_rng(0)
    x = np.c_[rng.normal(0, 5, (4, 3)), rng.uniform(10, 30, 4), rng.normal(0, 0.3, (4, 2))]
    u = np.c_[rng.uniform(-1, 1, 4), rng.uniform(-0.05, 0.05, 4)]
    x_next = x + rng.normal(0, 0.1, x.shape)
    u_prev = u + rng.normal(0, 0.1, u.shape)
    data = ResidualDataset.from_transitions(MODEL, x, u, x_next, u_prev=u_prev)
    for i in range(4):
        expect = B_D.T @ (x_next[i] - MODEL.step(x[i], u[i]))
        np.testing.assert_allclose(data.targets[i], expect, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(data.regressors("paper")[i], [*x[i, 3:6], *u[i]])
        np.testing.assert_array_equal(data.regressors("lagged")[i],
                                      [*x[i, 3:6], *u[i], *u_prev[i]])
    with pytest.raises(ValueError, match="unknown GP regressor"):
        data.regressors("other")
    assert data.metadata["nominal"] == nominal_fingerprint(MODEL)


def test_nominal_plant_has_zero_residual():
    plant = NominalPlant(PAPER_CAR)
    cfg = ExcitationConfig(duration_s=20.0)
    data = collect(lambda s: plant, MODEL, cfg, seed=1)
    assert np.abs(data.targets).max() < 1e-9


def test_excitation_covers_the_envelope(excitation):
    z = excitation.regressors("paper")
    assert len(excitation) == 3000
    assert z[:, 0].min() < 7 and z[:, 0].max() > 32              # 5–35 m/s
    assert z[:, 3].min() <= -0.95 and z[:, 3].max() >= 0.95      # full brake and throttle
    straight = np.mean(np.abs(z[:, 4]) < 0.005)
    assert 0.1 < straight < 0.9                                  # straight and curved
    # beyond the friction limit somewhere: lateral acceleration ≈ v_x ω above 0.9 g
    assert np.max(np.abs(z[:, 0] * z[:, 2])) > 0.9 * 9.81


def test_excitation_records_the_previous_command(excitation):
    """u_prev is the command of the step before; zero (actuators at rest) at episode starts."""
    cont = np.all(excitation.x[1:] == excitation.x_next[:-1], axis=1)
    np.testing.assert_array_equal(excitation.u_prev[1:][cont], excitation.u[:-1][cont])
    starts = np.r_[True, ~cont]
    assert starts.sum() == excitation.metadata["episodes"]
    np.testing.assert_array_equal(excitation.u_prev[starts], 0.0)
    assert np.abs(excitation.u - excitation.u_prev).max() > 0.05   # commands do change


def test_same_seed_same_data_other_seed_other_data(excitation):
    cfg = ExcitationConfig(duration_s=300.0, episode_s=30.0)
    again = collect(lambda s: DualTrackPlant(seed=s), MODEL, cfg, seed=4)
    np.testing.assert_array_equal(again.x, excitation.x)
    other = collect(lambda s: DualTrackPlant(seed=s), MODEL, cfg.replace(duration_s=20.0), seed=5)
    assert not np.allclose(other.x[:10], excitation.x[:10])


def test_save_load_and_append(excitation, tmp_path):
    path = excitation.save(tmp_path / "d.npz")
    back = ResidualDataset.load(path)
    for name in ("x", "u", "u_prev", "x_next", "targets"):
        np.testing.assert_array_equal(getattr(back, name), getattr(excitation, name))
    assert back.metadata["seed"] == 4 and back.metadata["plant"] == "dt"
    run = ResidualDataset.from_transitions(MODEL, back.x[:5], back.u[:5], back.x_next[:5],
                                           metadata={"source": "mpc", "scenario": "lap"},
                                           u_prev=back.u_prev[:5])
    both = ResidualDataset.concat([back, run])
    assert len(both) == len(back) + 5
    assert [r.get("source") for r in both.metadata["runs"]] == ["excitation", "mpc"]


def test_bad_datasets_are_rejected(tmp_path):
    with pytest.raises(GPDataError, match="x_next"):
        ResidualDataset.from_transitions(MODEL, np.zeros((3, 6)), np.zeros((3, 2)),
                                         np.zeros((2, 6)), u_prev=np.zeros((3, 2)))
    with pytest.raises(GPDataError, match="u_prev"):
        ResidualDataset.from_transitions(MODEL, np.zeros((3, 6)), np.zeros((3, 2)),
                                         np.zeros((3, 6)), u_prev=np.zeros((2, 2)))
    bad = tmp_path / "bad.npz"
    np.savez(bad, header=np.array('{"format": "platoonmpc-gp-dataset", "version": 2}'),
             targets=np.zeros((2, 3)), x=np.zeros((2, 6)), u=np.zeros((2, 2)),
             u_prev=np.zeros((2, 2)), x_next=np.zeros((3, 6)))
    with pytest.raises(GPDataError, match=r"bad.npz: dataset array 'x_next' has shape"):
        ResidualDataset.load(bad)
    old = tmp_path / "old.npz"
    np.savez(old, header=np.array('{"format": "platoonmpc-gp-dataset", "version": 1}'),
             z=np.zeros((2, 5)), targets=np.zeros((2, 3)), x=np.zeros((2, 6)),
             u=np.zeros((2, 2)), x_next=np.zeros((2, 6)))
    with pytest.raises(GPDataError, match=r"version 1 is not supported.*re-collect"):
        ResidualDataset.load(old)
    with pytest.raises(GPDataError, match="not found"):
        ResidualDataset.load(tmp_path / "none.npz")

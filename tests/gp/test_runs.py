"""GP data from closed-loop MPC runs: the recorded transitions, residuals of eq. (3)."""

import numpy as np
import pytest

from platoonmpc.cli import main
from platoonmpc.gp.data import ResidualDataset
from platoonmpc.gp.defaults import default_nominal
from platoonmpc.gp.files import GPDataError
from platoonmpc.gp.runs import dataset_from_run


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "lap"
    assert main(["run", "single-lap", "--out", str(out), "--quiet", "--no-figures"]) == 0
    return out


def test_run_transitions_and_residuals(run_dir):
    model = default_nominal()
    data = dataset_from_run(run_dir, model)
    ts = np.genfromtxt(run_dir / "timeseries.csv", delimiter=",", names=True)
    x = np.column_stack([ts[c] for c in ("X", "Y", "phi", "vx", "vy", "omega")])
    u = np.column_stack([ts["D"], ts["delta"]])
    assert len(data) == len(ts) - 1
    np.testing.assert_array_equal(data.x_next[:-1], data.x[1:])     # consecutive steps
    np.testing.assert_array_equal(data.u_prev[1:], data.u[:-1])     # previous command
    np.testing.assert_array_equal(data.u_prev[0], [0.0, 0.0])
    k = len(data) // 2                                              # one residual by hand
    expected = x[k + 1, 3:6] - model.step(x[k], u[k])[3:6]
    np.testing.assert_allclose(data.targets[k], expected, rtol=0, atol=1e-12)


def test_collect_from_run_only(run_dir, tmp_path, capsys):
    out = tmp_path / "runs.npz"
    assert main(["gp", "collect", "--duration", "0", "--from-run", str(run_dir),
                 "--out", str(out)]) == 0
    data = ResidualDataset.load(out)
    assert len(data) == len(dataset_from_run(run_dir, default_nominal()))
    assert data.metadata["source"] == "closed-loop run"


def test_not_a_run_directory(tmp_path):
    with pytest.raises(GPDataError, match="not a run directory"):
        dataset_from_run(tmp_path, default_nominal())

"""``platoonmpc gp collect | train | eval`` end to end on a small problem."""

import json

import numpy as np
import pytest

from platoonmpc.cli import main
from platoonmpc.gp.data import ResidualDataset
from platoonmpc.gp.sparse import SparseGP


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("gp")
    assert main(["gp", "collect", "--out", str(d / "train.npz"), "--seed", "3",
                 "--duration", "150"]) == 0
    assert main(["gp", "collect", "--out", str(d / "test.npz"), "--seed", "4",
                 "--duration", "60"]) == 0
    assert main(["gp", "train", str(d / "train.npz"), "--out", str(d / "model.npz"),
                 "--inducing", "25", "--n-hyper", "150"]) == 0
    return d


def test_collect_records_provenance(files):
    data = ResidualDataset.load(files / "train.npz")
    assert len(data) == 1500
    meta = data.metadata
    assert meta["seed"] == 3 and meta["plant"]["class"] == "DualTrackPlant"
    assert meta["plant"]["params"]["m"] == 1300.0
    assert {"platoonmpc", "numpy", "casadi", "scikit-learn"} <= set(meta["versions"])


def test_eval_json_reports_per_output_metrics(files, capsys):
    capsys.readouterr()
    assert main(["gp", "eval", str(files / "model.npz"), str(files / "test.npz"), "--json"]) == 0
    m = json.loads(capsys.readouterr().out)
    for key in ("rmse_nominal", "rmse_gp", "rmse_reduction", "coverage_2sigma"):
        assert len(m[key]) == 3
    np.testing.assert_allclose(m["rmse_reduction"],
                               1 - np.array(m["rmse_gp"]) / np.array(m["rmse_nominal"]))
    test = ResidualDataset.load(files / "test.npz")
    np.testing.assert_allclose(m["rmse_nominal"], np.sqrt(np.mean(test.targets**2, axis=0)))
    assert min(m["rmse_reduction"]) > 0.2          # even this small GP helps on new data
    assert m["regressor"] == "lagged"                # the default
    assert SparseGP.load(files / "model.npz").inducing_.shape == (25, 7)


def test_bad_files_are_one_line_errors(files, tmp_path, capsys):
    junk = tmp_path / "junk.npz"
    junk.write_text("nope")
    capsys.readouterr()
    assert main(["gp", "eval", str(junk), str(files / "test.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("platoonmpc: error:") and "not a readable" in err and "\n" not in err
    assert main(["gp", "train", str(tmp_path / "none.npz"), "--out", str(tmp_path / "m.npz")]) == 2
    assert "not found" in capsys.readouterr().err

"""Campaign plots from a synthetic result table: binning, the figures, the summary and
errors naming --campaign."""

import numpy as np
import pytest

from platoonmpc.errors import ConfigError
from platoonmpc.report import campaign_plots as cp

from .conftest import campaign_table, write_campaign


def test_plots_and_summary_from_a_table(campaign_dir, tmp_path):
    out = tmp_path / "fig"
    s = cp.campaign_plots(campaign_dir, out)
    assert s.runs == 25 and s.ok == 24 and s.failed == 1
    assert s.collisions == 0 and s.lane_violations == 0
    df = campaign_table()
    assert s.min_gap_m == pytest.approx(df[df.status == "ok"].min_gap_cog_m.min())
    assert s.figures == ["figures/campaign_min_gap.png", "figures/campaign_regimes.png"]
    for name in ("campaign_min_gap.png", "campaign_regimes.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_per_bin_values_match_a_groupby():
    df = campaign_table()
    ok = df[df.status == "ok"]
    centres, groups = cp._per_bin(ok, "min_gap_cog_m")
    expected = ok.groupby("param_loss").min_gap_cog_m.median()
    assert np.allclose(centres, expected.index)
    assert np.allclose([np.median(g) for g in groups], expected.to_numpy())


def test_many_loss_rates_are_binned():
    loss = np.random.default_rng(1).uniform(0, 0.5, 300)
    idx, centres = cp.loss_bins(loss)
    assert centres.size <= cp.BINS and idx.min() == 0 and idx.max() == centres.size - 1
    for i, c in enumerate(centres):
        assert c == pytest.approx(loss[idx == i].mean())
    assert np.all(np.diff(centres) > 0)
    few = np.array([0.3, 0.0, 0.1, 0.1])
    idx, centres = cp.loss_bins(few)
    assert centres.tolist() == [0.0, 0.1, 0.3] and idx.tolist() == [2, 0, 1, 1]


def test_table_without_loss_column_says_so(tmp_path):
    folder = write_campaign(tmp_path / "c", campaign_table().drop(columns=["param_loss"]))
    s = cp.campaign_plots(folder, tmp_path / "fig")
    assert s.figures == [] and "param_loss" in s.message
    assert not (tmp_path / "fig").exists()


def test_missing_table_or_column_names_the_option(tmp_path):
    with pytest.raises(ConfigError, match="--campaign .*no results/"):
        cp.read_results(tmp_path)
    folder = write_campaign(tmp_path / "c", campaign_table().drop(columns=["regime_acc_s"]))
    with pytest.raises(ConfigError, match="regime_acc_s"):
        cp.read_results(folder)


def test_regime_shares_sum_to_100_per_run():
    df = campaign_table()
    ok = df[df.status == "ok"]
    sh = cp.regime_shares(ok)
    cols = list(cp.REGIME_COLUMNS)
    assert np.allclose(sh[cols].sum(axis=1), 100.0)
    k = ok.index[5]
    assert sh.loc[k, "regime_acc_s"] == pytest.approx(
        100 * ok.loc[k, "regime_acc_s"] / ok.loc[k, cols].sum())

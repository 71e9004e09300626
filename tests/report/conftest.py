import numpy as np
import pandas as pd
import pytest


def campaign_table(n_per_loss: int = 6, losses=(0.0, 0.1, 0.2, 0.3), seed: int = 0):
    """A campaign result table of the columns ``platoonmpc campaign`` writes: the gap
    shrinks and the followers spend longer degraded / in ACC as the loss rate grows."""
    rng = np.random.default_rng(seed)
    rows = []
    for loss in losses:
        for k in range(n_per_loss):
            deg = 4 * 60 * min(1.0, 2 * loss) * rng.uniform(0.8, 1.0)
            acc = 4 * 60 * loss * 0.5 * rng.uniform(0.8, 1.0)
            rows.append({"run_id": f"r{len(rows)}", "status": "ok", "param_loss": loss,
                         "param_gp": bool(k % 2), "min_gap_cog_m": 13.8 - 8 * loss
                         + rng.normal(0, 0.1), "d_safe_m": 8.0, "collisions": 0,
                         "lane_violations": 0, "regime_operational_s": 240 - deg - acc,
                         "regime_degraded_s": deg, "regime_acc_s": acc})
    rows.append(dict(rows[0], run_id="bad", status="failed", min_gap_cog_m=None))
    return pd.DataFrame(rows)


def write_campaign(folder, df):
    (folder / "results").mkdir(parents=True)
    df.to_parquet(folder / "results" / "part-0.parquet", index=False)
    return folder


@pytest.fixture
def campaign_dir(tmp_path):
    return write_campaign(tmp_path / "campaign", campaign_table())

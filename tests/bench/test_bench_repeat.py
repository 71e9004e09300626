"""``run_bench_platoon(repeat=R)``: interleaved rounds, each row the median run."""

from __future__ import annotations

import numpy as np
import pytest

from platoonmpc.sim.bench_platoon import run_bench_platoon


def test_repeated_platoon_bench_reports_the_median_run_and_every_round():
    res = run_bench_platoon(cars=(2, 3), duration_s=1.0, repeat=3)
    assert res["repeat"] == 3
    for k, row in enumerate(res["platoon"]):
        runs = row["realtime_factor_runs"]
        assert len(runs) == 3 and all(r > 0 for r in runs)
        assert row["realtime_factor"] == sorted(runs)[1]        # the median run's factor
        assert row["realtime_factor_best"] == max(runs)
        ratios = row["per_car_cost_vs_first_runs"]
        assert row["per_car_cost_vs_first"] == pytest.approx(np.median(ratios))
        if k == 0:  # the first size against itself, in every round
            assert ratios == [1.0, 1.0, 1.0] and row["per_car_cpu_vs_first_runs"] == [1.0] * 3


def test_one_round_has_no_run_lists_and_bad_repeat_is_an_error():
    res = run_bench_platoon(cars=(2,), duration_s=1.0)
    assert "realtime_factor_runs" not in res["platoon"][0] and res["repeat"] == 1
    with pytest.raises(ValueError, match="repeat must be in 1..20"):
        run_bench_platoon(cars=(2,), duration_s=1.0, repeat=0)


def test_every_run_is_bracketed_by_the_host_probe_and_its_relative_speed_is_reported():
    res = run_bench_platoon(cars=(2, 3), duration_s=1.0, repeat=2)
    probes = [p for row in res["platoon"] for p in row["host_probe_ms_runs"]]
    assert all(0 < p < 1e3 for p in probes)
    for row in res["platoon"]:
        # 1 for the fastest probe of all runs, the ratio to it for the others
        assert row["host_speed_runs"] == pytest.approx(
            [min(probes) / p for p in row["host_probe_ms_runs"]])
        assert all(0 < h <= 1 for h in row["host_speed_runs"])
    assert max(h for row in res["platoon"] for h in row["host_speed_runs"]) == 1.0
    from platoonmpc.sim.bench_platoon import format_platoon
    text = format_platoon(res)
    assert "2 cars, every round's RT factor @ host speed: " in text


"""The benchmark runs and reports what the README quotes (no timing assertions)."""

import numpy as np
import pytest

from platoonmpc.cli import main
from platoonmpc.mpc import default_config
from platoonmpc.road.centerline import Centerline
from platoonmpc.sim import bench
from platoonmpc.sim.bench import (bench_backend, bench_qp_replay, closed_loop_cost, format_table,
                                  run_bench)


def test_closed_loop_cost_hand_computed():
    ref = Centerline(np.c_[np.linspace(0, 100, 20), np.zeros(20)], left_width=2.0, right_width=2.0)
    w = default_config().weights.replace(q_c=2.0, q_l=3.0, q_phi=5.0, q_omega=7.0, q_s=11.0,
                                         R=(1.0, 10.0, 0.0), S=(10.0, 1000.0, 1.0))
    log = {"e_c": np.array([0.1, -0.2]), "e_l": np.array([0.0, 0.05]),
           "phi": np.array([0.01, 2 * np.pi - 0.02]),  # 2π − 0.02 wraps to −0.02
           "omega": np.array([0.1, 0.0]), "s": np.array([10.0, 12.0]),
           "s_ref": np.array([10.5, 12.0]), "D": np.array([0.2, 0.3]),
           "delta": np.array([0.01, -0.01]), "v_theta": np.array([20.0, 21.0])}
    step0 = 2 * 0.01 + 0 + 5 * 1e-4 + 7 * 0.01 + 11 * 0.25 + 0.04 + 10 * 1e-4
    step1 = 2 * 0.04 + 3 * 0.0025 + 5 * 4e-4 + 0 + 0 + 0.09 + 10 * 1e-4 \
        + 10 * 0.01 + 1000 * 4e-4 + 1.0  # Δu = (0.1, −0.02, 1)
    assert closed_loop_cost(log, ref, w) == pytest.approx(step0 + step1, rel=1e-12)


def test_bench_backend_reports_percentiles():
    r = bench_backend("daqp", "single-lap", duration_s=1.5)
    # the back-end's own clock is read on every step the car took (its phased step too)
    assert len(r["samples"]["qp_solver_ms"]) == len(r["samples"]["step_ms"]) > 0
    assert r["step_ms"]["max"] >= r["step_ms"]["p99"] >= r["step_ms"]["median"] >= 0.0
    assert r["qp_solver_ms"]["median"] <= r["qp_native_ms"]["median"] <= r["qp_ms"]["median"]
    assert 0.0 <= r["solver_calls_zero_fraction"] <= 1.0
    called = r["qp_solver_called_ms"]  # None when every step was solved without a call
    assert called["median"] is None or called["median"] > 0.0
    assert r["qp_failures"] == 0 and r["closed_loop_cost"] > 0


def test_quick_bench_has_the_issue_keys(monkeypatch):
    monkeypatch.setattr(bench, "QUICK_DURATION_S", 1.0)
    res = run_bench(quick=True, backends=("daqp", "hpipm"))
    for b in ("daqp", "hpipm"):
        for key in ("step_ms_median", "step_ms_p99", "qp_ms_median", "qp_ms_p99"):
            assert res["backends"][b][key] >= 0.0
    assert res["backends"]["hpipm"]["qp_solver_ms_median"] is None  # not reported by HPIPM
    assert res["nmpc_step_ms_median"] > 0.0
    ratio = res["rti_vs_nmpc_cost_ratio"]
    assert ratio["worst"] == max(ratio["single-lap"], ratio["single-braking"]) > 0.0
    gp_on, gp_off = res["backends"]["daqp+gp"], res["backends"]["daqp"]
    assert gp_on["gp_ms_median"] > 0.0 and gp_off["gp_ms_median"] == 0.0  # GP share measured
    assert gp_on["gp_ms"]["median"] <= gp_on["step_ms"]["median"]        # inside the step
    table = format_table(res)
    assert "nmpc (ipopt)" in table and "--quick" in table and "GP share" in table


def test_bench_command_is_registered(capsys):
    with pytest.raises(SystemExit) as err:
        main(["bench", "--help"])
    assert err.value.code == 0
    assert "--quick" in capsys.readouterr().out


def test_qp_replay_times_the_qps_with_a_solver_call():
    r = bench_qp_replay("single-stop", duration_s=None, reps=3)
    assert r["qps"] >= 1  # the stop and the drive-off reach the input and friction rows
    assert r["rows_median"] >= 1 and r["rounds_max"] >= 1
    assert 0.0 < r["solver_ms"]["median"] <= r["native_ms"]["median"]
    assert len(r["samples"]["native_ms"]) == 3 * r["qps"]


def test_repeated_closed_loops_pool_their_steps():
    one = bench_backend("daqp", "single-lap", duration_s=1.0)
    two = bench_backend("daqp", "single-lap", duration_s=1.0, repeat=2)
    assert two["repeat"] == 2 and len(two["step_ms_medians"]) == 2
    assert len(two["samples"]["step_ms"]) == 2 * len(one["samples"]["step_ms"])
    assert two["contouring_rms_m"] == one["contouring_rms_m"]  # deterministic loop


def test_bench_repeat_out_of_range_is_a_clear_error(capsys):
    with pytest.raises(SystemExit) as err:
        main(["bench", "--repeat", "0"])
    assert err.value.code == 2
    assert "--repeat must be an integer in 1..20" in capsys.readouterr().err


def test_platoon_bench_rows_have_the_issue_keys_and_time_the_estimator():
    from platoonmpc.sim.bench_platoon import run_bench_platoon

    res = run_bench_platoon(cars=(2, 3), duration_s=1.0, sensing=True)
    rows = res["platoon"]
    assert [r["cars"] for r in rows] == [2, 3]
    for r in rows:
        assert {"cars", "realtime_factor", "step_ms_median", "step_ms_p99"} <= set(r)
        assert r["realtime_factor"] > 0 and r["realtime_factor_cpu"] > 0
        assert r["step_with_estimator_ms_median"] > r["step_ms_median"]  # the EKF costs
        assert r["collisions"] == 0 and r["qp_failures"] == 0

"""The benchmark runs and reports what the README quotes (no timing assertions)."""

from platoonmpc.cli import main
from platoonmpc.sim.bench import bench_backend, format_table


def test_bench_backend_reports_percentiles():
    r = bench_backend("daqp", "single-lap", duration_s=1.5)
    for key in ("step_ms_median", "step_ms_p99", "qp_ms_median", "qp_ms_p99"):
        assert r[key] >= 0.0
    assert r["step_ms"]["max"] >= r["step_ms"]["p99"] >= r["step_ms"]["median"]
    assert r["qp_failures"] == 0
    table = format_table({"backends": {"daqp": r}, "note": "n"})
    assert "daqp" in table


def test_bench_command_is_registered(capsys):
    try:
        main(["bench", "--help"])
    except SystemExit as err:
        assert err.code == 0
    assert "--quick" in capsys.readouterr().out

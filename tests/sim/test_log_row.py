"""The log row writer (simulator._row_writer) against NumPy's row assignment: the same
doubles, and what it does not take left to NumPy."""

import math

import numpy as np
import pytest

from platoonmpc.sim import simulator as S


@pytest.fixture
def put():
    put = S._row_writer()
    if put is None:
        pytest.skip("no compiler or no Python headers: NumPy's assignment only")
    return put


def test_rows_equal_numpy_assignment(put):
    rng = np.random.default_rng(1)
    m = len(S.SERIES)
    pool = [0.0, -0.0, math.nan, math.inf, -math.inf, 5e-324, 1.5, -2, 0, 7, True, False,
            2 ** 53 + 1, -(2 ** 60) - 3, np.float64(-0.0), np.float64(3.25), np.float64("nan")]
    for order in ("F", "C"):
        a = np.full((40, m), np.nan, order=order)
        b = a.copy(order=order)
        for trial in range(400):
            k = int(rng.integers(40))
            row = tuple(pool[i] if i < len(pool) else float(rng.normal()) * 10.0 ** rng.integers(-300, 300)
                        for i in rng.integers(0, len(pool) + 6, m))
            assert put(a, k, row) is True
            b[k] = row
        assert a.tobytes() == b.tobytes() and np.array_equal(np.signbit(a), np.signbit(b))


def test_what_it_does_not_take_is_left_alone(put):
    m = len(S.SERIES)
    a = np.zeros((5, m), order="F")
    good = (1.0,) * m
    for table, k, row in [(a, 2, (1.0,) * (m - 1)), (a, 5, good), (a, -1, good),
                          (a, 1, good[:-1] + (None,)), (a, 1, good[:-1] + (np.int64(3),)),
                          (a, 1, good[:-1] + (np.array(2.0),)), (a, 1, list(good)),
                          (a.astype(np.float32), 1, good), (a[:, 0], 1, good)]:
        assert put(table, k, row) is False
    assert not a.any()


def test_log_row_without_the_writer_is_the_same(monkeypatch, put):
    """_log_row on a recorded-like record, with the writer and with NumPy's assignment."""
    rec = S.StepRecord(np.zeros(2), np.array([0.1, -0.02, 20.5]), 10.0, -0.1, 0.02, 11.0, 20.0,
                       0.0, 1, 2, 0.0, 0.0, 30.0, 0.5, 3, 1, 9.5, 0.1,
                       dict(zip(S.TIMING_KEYS, (4, 1.5, 1.2, 0.3, 2.0, 0.0))))
    x = np.array([1.0, 2.0, 0.1, 20.0, -0.0, 0.01])
    a = np.full((3, len(S.SERIES)), np.nan, order="F")
    b = a.copy(order="F")
    S._log_row(a, 1, 0.1, x, rec, None)
    monkeypatch.setattr(S, "_ROW", [None])
    S._log_row(b, 1, 0.1, x, rec, None)
    assert a.tobytes() == b.tobytes()

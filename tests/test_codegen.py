"""Run-time code generation: same numbers as CasADi's interpreter, cached, fallback."""

import ctypes
import os
import warnings

import casadi as ca
import numpy as np
import pytest

from platoonmpc import codegen


def _fn():
    x = ca.SX.sym("x", 3)
    return ca.Function("cg_test_fn", [x], [ca.sin(x) * ca.exp(x[0]), ca.jacobian(ca.sin(x), x)])


@pytest.mark.skipif(codegen.find_compiler() is None, reason="no C compiler on this machine")
def test_compiled_matches_interpreted_and_is_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("PLATOONMPC_CACHE", str(tmp_path))
    f = _fn()
    g = codegen.compiled(f)
    libs = list((tmp_path / "codegen").glob("*.so"))
    assert len(libs) == 1
    mtime = libs[0].stat().st_mtime_ns
    x = np.array([0.3, -1.2, 2.0])
    for a, b in zip(f(x), g(x)):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-14)
    codegen.compiled(f)  # second build is a cache hit: the library is not rewritten
    assert libs[0].stat().st_mtime_ns == mtime


def test_fallback_without_compiler_warns_once(monkeypatch):
    monkeypatch.setattr(codegen, "find_compiler", lambda: None)
    monkeypatch.setattr(codegen, "_WARNED", False)
    f = _fn()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        g1 = codegen.compiled(f)
        g2 = codegen.compiled(f)
    assert g1 is f and g2 is f
    msgs = [w for w in caught if "no C compiler" in str(w.message)]
    assert len(msgs) == 1


def test_casadi_source_is_what_compiled_builds(tmp_path, monkeypatch):
    """The road kernels append to casadi_source(fn): it is the code compiled() builds
    (the same bytes, so the same cache entry)."""
    monkeypatch.setenv("PLATOONMPC_CACHE", str(tmp_path))
    f = _fn()
    src = codegen.casadi_source(f)
    assert f.name() in src and "casadi_real" in src
    codegen.compiled(f)
    (lib,) = (tmp_path / "codegen").glob("*.so")
    assert lib.name.startswith(f.name() + "_")
    assert codegen.casadi_source(f) == src   # deterministic: a rebuild hits the cache


def test_compiled_c_once_builds_loads_and_declares_once(tmp_path, monkeypatch):
    monkeypatch.setenv("PLATOONMPC_CACHE", str(tmp_path))
    built, declared = [], []

    def source():
        built.append(1)
        return "long long pmpc_test_seven(void) { return 7; }\n"

    def declare(lib):
        declared.append(lib)
        lib.pmpc_test_seven.restype = ctypes.c_longlong

    name = f"pmpc_test_once_{os.getpid()}"
    a = codegen.compiled_c_once(name, source, declare)
    b = codegen.compiled_c_once(name, source, declare)
    if codegen.find_compiler() is None:
        assert a is None and b is None
        return
    assert a is b and len(built) == 1 and declared == [a]
    assert a.pmpc_test_seven() == 7


def test_buffered_call_equals_the_dm_call():
    """Buffers in CasADi's column-major layout: same values as the DM interface."""
    x, M = ca.SX.sym("x", 3), ca.SX.sym("M", 2, 3)
    f = ca.Function("cg_buf_fn", [x, M], [M @ x, ca.sin(x) * x[0], x @ x.T])
    b = codegen.Buffered(f)
    xv, Mv = np.array([0.3, -1.2, 2.0]), np.arange(6.0).reshape(2, 3)
    # a matrix input is given as (size2, size1) in C order, i.e. its transpose
    outs = b(xv, Mv.T)
    ref = f(xv, Mv)
    np.testing.assert_allclose(outs[0], np.asarray(ref[0]).ravel(), atol=1e-15)
    np.testing.assert_allclose(outs[1], np.asarray(ref[1]).ravel(), atol=1e-15)
    np.testing.assert_allclose(outs[2].T, np.asarray(ref[2]), atol=1e-15)
    assert b(2 * xv, Mv.T)[0] == pytest.approx(2 * np.asarray(ref[0]).ravel())  # reusable


_EXT = r"""
#define PY_SSIZE_T_CLEAN
#include <Python.h>
static PyObject *twice(PyObject *self, PyObject *arg) {
    return PyFloat_FromDouble(2.0 * PyFloat_AsDouble(arg));
}
static PyMethodDef methods[] = {{"twice", twice, METH_O, NULL}, {NULL, NULL, 0, NULL}};
static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "cg_test_ext", NULL, -1, methods};
PyMODINIT_FUNC PyInit_cg_test_ext(void) { return PyModule_Create(&module); }
"""


@pytest.mark.skipif(codegen.find_compiler() is None, reason="no C compiler on this machine")
def test_compiled_extension_is_built_cached_and_imported(tmp_path, monkeypatch):
    monkeypatch.setenv("PLATOONMPC_CACHE", str(tmp_path))
    mod = codegen.compiled_extension("cg_test_ext", _EXT)
    if mod is None:
        pytest.skip("no Python headers on this machine")
    assert mod.twice(1.5) == 3.0
    (lib,) = (tmp_path / "codegen").glob("cg_test_ext_*.so")
    stamp = lib.stat().st_mtime_ns
    assert codegen.compiled_extension("cg_test_ext", _EXT).twice(2.0) == 4.0
    assert lib.stat().st_mtime_ns == stamp  # from the cache


def test_compiled_extension_is_none_without_headers_or_codegen(tmp_path, monkeypatch):
    monkeypatch.setenv("PLATOONMPC_CACHE", str(tmp_path))
    monkeypatch.setattr(codegen.sysconfig, "get_paths", lambda: {"include": str(tmp_path)})
    monkeypatch.setattr(codegen, "_NO_HEADERS_SAID", False)
    with pytest.warns(RuntimeWarning, match=r"no Python headers .* NumPy paths"):
        assert codegen.compiled_extension("cg_test_ext", _EXT) is None
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # said once
        assert codegen.compiled_extension("cg_test_ext", _EXT) is None
    monkeypatch.setenv("PLATOONMPC_NO_CODEGEN", "1")
    monkeypatch.setattr(codegen, "_WARNED", True)  # (its one warning is tested above)
    assert codegen.compiled_extension("cg_test_ext", _EXT) is None

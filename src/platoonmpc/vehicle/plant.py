"""Plants: the "real" cars the simulator drives and the controller does not know.

A plant is any object satisfying :class:`Plant`: ``reset(state)``, ``step(u, dt)`` and a
``state`` read-out, all in the 6-state ``[X, Y, phi, vx, vy, omega]`` of eq. (1) (m, m,
rad, m/s, m/s, rad/s) and the input ``u = [D, delta]`` (normalised drive/brake in
[-1, 1], front steering angle in rad). Two are bundled:

* :class:`DualTrackPlant` — the stand-in for the paper's Vehicle Body 3DOF block
  (Section II): load transfer, Pacejka tires with combined slip, drag, rolling
  resistance, actuator lags, friction-limited braking, power-limited rear drive; seeded
  process and measurement noise. Equations in :mod:`.plant_model` and docs/plant.md.
* :class:`NominalPlant` — eq. (1) itself, integrated by RK4; with the default step it
  reproduces ``NominalModel(params).step`` (zero model mismatch).
"""

from __future__ import annotations

import ctypes
import math
from functools import lru_cache
from typing import Protocol, runtime_checkable

import casadi as ca
import numpy as np

from ..codegen import Buffered, casadi_source, compiled, compiled_c, compiled_extension
from .nominal import NU, NX, dynamics_expr, rk4_expr
from .params import PAPER_CAR, VehicleParams
from .disturbance import Disturbance, DisturbanceConfig, as_disturbance_config
from .plant_model import (CALM, DISTURBANCE_NAMES, INTERNAL_NAMES, NE, NW, NZ, plant_integrator,
                          resolved_step, rk4_step_symbolic)
from .plant_params import PlantNoise, PlantParams

DT_MAX = 1.0  # s: longest step() accepted


@runtime_checkable
class Plant(Protocol):
    """What the simulator needs of a car: set it, drive it, read it."""

    @property
    def state(self) -> np.ndarray:
        """True 6-state ``[X, Y, phi, vx, vy, omega]`` (a copy)."""

    def reset(self, state) -> None:
        """Place the car at the 6-state ``state``."""

    def step(self, u, dt: float) -> np.ndarray:
        """Hold ``u = [D, delta]`` for ``dt`` seconds; return the new 6-state."""


def check_vector(name: str, value, n: int) -> np.ndarray:
    """``value`` as a finite float vector of ``n`` entries, or ValueError naming ``name``."""
    arr = np.asarray(value, dtype=float)
    if arr.size != n or arr.ndim > 2:
        raise ValueError(f"{name} must have {n} entries, got shape {arr.shape}")
    arr = arr.reshape(n)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


def check_dt(dt) -> float:
    """``dt`` as a float in (0, DT_MAX] s, or ValueError naming ``dt``."""
    try:
        dt = float(dt)
    except (TypeError, ValueError):
        raise ValueError(f"dt must be a number of seconds, got {dt!r}") from None
    if not (0.0 < dt <= DT_MAX):
        raise ValueError(f"dt must be in (0, {DT_MAX}] s, got {dt}")
    return dt


@lru_cache(maxsize=64)
def _period_function(p: PlantParams, n_sub: int) -> ca.Function:
    """The chain of ``n_sub`` RK4 steps ``(z, u, w, e, h) -> z⁺`` before compilation."""
    step = rk4_step_symbolic(p)
    if n_sub == 1:
        return step
    chain = step.mapaccum("plant_chain", n_sub)
    Z, U, W, E, H = (ca.MX.sym(name, size) for name, size in
                     (("z", NZ), ("u", 2), ("w", NW), ("e", NE), ("h", 1)))
    zs = chain(Z, ca.repmat(U, 1, n_sub), ca.repmat(W, 1, n_sub), ca.repmat(E, 1, n_sub),
               ca.repmat(H, 1, n_sub))
    return ca.Function(f"plant_period{n_sub}", [Z, U, W, E, H], [zs[:, -1]])


@lru_cache(maxsize=64)
def period_integrator(p: PlantParams, n_sub: int) -> ca.Function:
    """:func:`~.plant_model.plant_integrator` ``(z, u, w, e, h) -> z⁺`` with the chain of
    ``n_sub`` RK4 steps compiled as one loop in C.

    The RK4 step is :func:`~.plant_model.rk4_step` before compilation
    (:func:`~.plant_model.rk4_step_symbolic`: the same code and the same numbers), left
    symbolic here so that the code generator emits its ``mapaccum`` as a C loop around
    it: the chain compiled as an MX
    graph of calls to the separately compiled step costs ≈ 10 µs of call overhead per
    0.1 s period (22 steps). Without a C compiler, :func:`plant_integrator` itself.
    """
    fn = _period_function(p, n_sub)
    out = compiled(fn)
    return plant_integrator(p, n_sub) if out is fn else out


_PERIOD_CALL = r"""
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stdint.h>
#include <string.h>

typedef int (*casadi_fn)(const double **, double **, long long *, double *, int);

/* n (<= 64) floats of a 1-D float64 buffer (any stride) into out; 0 and an error set if
   it is not one */
static int get(PyObject *obj, Py_ssize_t n, double *out, int writable, Py_buffer *keep) {
    Py_buffer b;
    int flags = PyBUF_STRIDES | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0);
    if (PyObject_GetBuffer(obj, &b, flags) < 0) return 0;
    if (b.ndim != 1 || b.itemsize != 8 || strcmp(b.format, "d") != 0 || b.shape[0] != n
            || (writable && b.strides[0] != 8)) {
        PyBuffer_Release(&b);
        PyErr_SetString(PyExc_ValueError, "period: float64 vectors of the function's sizes");
        return 0;
    }
    for (Py_ssize_t i = 0; i < n; ++i) out[i] = *(double *)((char *)b.buf + i * b.strides[0]);
    if (keep) *keep = b;
    else PyBuffer_Release(&b);
    return 1;
}

/* period(fn, sizes, work, z, u, w, e, h): z <- fn(z, u, w, e, h) in place, for a CasADi
   function fn (entry point address) of inputs of sizes[0..3] (z: also the output) and a
   scalar h; sizes[4..7] its sz_arg, sz_res, sz_iw, sz_w; work a float64 buffer of at
   least sz_arg + sz_res + sz_iw + sz_w entries */
static PyObject *period(PyObject *self, PyObject *const *a, Py_ssize_t n) {
    if (n != 8) {
        PyErr_SetString(PyExc_TypeError, "period takes 8 arguments");
        return NULL;
    }
    casadi_fn fn = (casadi_fn)PyLong_AsVoidPtr(a[0]);
    if (PyErr_Occurred()) return NULL;
    long long sz[8];
    PyObject *sizes = a[1];
    if (!PyTuple_Check(sizes) || PyTuple_GET_SIZE(sizes) != 8) {
        PyErr_SetString(PyExc_TypeError, "period: sizes is a tuple of 8 ints");
        return NULL;
    }
    for (int i = 0; i < 8; ++i) sz[i] = PyLong_AsLongLong(PyTuple_GET_ITEM(sizes, i));
    double h = PyFloat_AsDouble(a[7]);
    if (PyErr_Occurred()) return NULL;
    for (int i = 0; i < 4; ++i)
        if (sz[i] < 1 || sz[i] > 64) {
            PyErr_SetString(PyExc_ValueError, "period: input sizes in 1..64");
            return NULL;
        }
    if (sz[4] < 5 || sz[5] < 1 || sz[6] < 0 || sz[7] < 0) {
        PyErr_SetString(PyExc_ValueError, "period: bad work sizes");
        return NULL;
    }
    double z0[64], u[64], w[64], e[64];
    Py_buffer zb, wb;
    if (PyObject_GetBuffer(a[2], &wb, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) < 0)
        return NULL;
    if (wb.itemsize != 8 || strcmp(wb.format, "d") != 0
            || wb.len < 8 * (sz[4] + sz[5] + sz[6] + sz[7])) {
        PyBuffer_Release(&wb);
        PyErr_SetString(PyExc_ValueError, "period: work too small");
        return NULL;
    }
    if (!get(a[3], sz[0], z0, 1, &zb)) {
        PyBuffer_Release(&wb);
        return NULL;
    }
    PyObject *ret = NULL;
    if (get(a[4], sz[1], u, 0, NULL) && get(a[5], sz[2], w, 0, NULL)
            && get(a[6], sz[3], e, 0, NULL)) {
        const double **arg = (const double **)wb.buf;
        double **res = (double **)((char *)wb.buf + 8 * sz[4]);
        long long *iw = (long long *)((char *)wb.buf + 8 * (sz[4] + sz[5]));
        double *work = (double *)((char *)wb.buf + 8 * (sz[4] + sz[5] + sz[6]));
        arg[0] = z0; arg[1] = u; arg[2] = w; arg[3] = e; arg[4] = &h;
        res[0] = (double *)zb.buf;
        if (fn(arg, res, iw, work, 0))
            PyErr_SetString(PyExc_RuntimeError, "the compiled plant period reported a failure");
        else {
            Py_INCREF(Py_None);
            ret = Py_None;
        }
    }
    PyBuffer_Release(&zb);
    PyBuffer_Release(&wb);
    return ret;
}

static PyMethodDef methods[] = {
    {"period", (PyCFunction)(void (*)(void))period, METH_FASTCALL, NULL},
    {NULL, NULL, 0, NULL}};

static struct PyModuleDef module = {PyModuleDef_HEAD_INIT, "pmpc_plant_calls", NULL, -1,
                                    methods};

PyMODINIT_FUNC PyInit_pmpc_plant_calls(void) { return PyModule_Create(&module); }
"""

_CALLS: list = []  # [module or None] once tried


class _NativePeriod:
    """The compiled period of :func:`period_integrator` (the very library
    :func:`~platoonmpc.codegen.compiled` built and CasADi loaded: the same machine code)
    called from a small extension module on the plant's own arrays: ``z`` updated in
    place, no copies in or out, no CasADi call layer (measured: ≈ 1 µs of a step's
    ≈ 26 µs in a tight loop, the compiled RK4 chain being the rest; in the 5-car closed
    loop, with its cold caches, the step went from ≈ 33 to ≈ 28 µs with this plant's
    other trims).
    :meth:`make` gives None where it cannot (no compiler, no Python headers), and the
    plant calls the function through :class:`~platoonmpc.codegen.Buffered` instead."""

    def __init__(self, mod, addr: int, sizes: tuple, lib):
        self._period, self._addr, self._sizes, self._lib = mod.period, addr, sizes, lib
        self._work = np.zeros(sum(sizes[4:]) + 1)  # this plant's own work memory

    @classmethod
    def make(cls, p: PlantParams, n_sub: int) -> "_NativePeriod | None":
        if not _CALLS:
            _CALLS.append(compiled_extension("pmpc_plant_calls", _PERIOD_CALL))
        entry = _native_entry(p, n_sub) if _CALLS[0] is not None else None
        return None if entry is None else cls(_CALLS[0], *entry)

    def __call__(self, z: np.ndarray, u: np.ndarray, w: np.ndarray, e: np.ndarray,
                 h: float) -> None:
        """``z`` ← the period from ``z`` (in place)."""
        self._period(self._addr, self._sizes, self._work, z, u, w, e, h)


@lru_cache(maxsize=64)
def _native_entry(p: PlantParams, n_sub: int):
    """(entry point address, sizes, library) of :func:`period_integrator`'s compiled code,
    or None where it is not compiled."""
    fn = _period_function(p, n_sub)
    if period_integrator(p, n_sub).class_name() != "External":  # interpreted: no library
        return None
    lib = compiled_c(fn.name(), casadi_source(fn))  # the same cache entry: the same library
    if lib is None:
        return None
    work = [ctypes.c_longlong() for _ in range(4)]
    getattr(lib, f"{fn.name()}_work")(*(ctypes.byref(v) for v in work))
    ins = tuple(fn.nnz_in(i) for i in range(4))
    if fn.n_in() != 5 or fn.n_out() != 1 or fn.nnz_in(4) != 1 or fn.nnz_out(0) != ins[0]:
        return None
    addr = ctypes.cast(getattr(lib, fn.name()), ctypes.c_void_p).value
    return addr, ins + tuple(int(v.value) for v in work), lib


def sub_steps(dt: float, max_step: float) -> int:
    """Number of equal sub-steps of at most ``max_step`` covering ``dt`` (1e-9 slack)."""
    return max(1, math.ceil(dt / max_step - 1e-9))


class DualTrackPlant:
    """Dual-track "real car": the paper's Vehicle Body 3DOF block stand-in.

    Parameters
    ----------
    params : PlantParams
        Physics (defaults: the paper's car, calibrated to ``PAPER_CAR``).
    noise : PlantNoise
        Process/measurement noise standard deviations (default: none).
    seed : int, numpy.random.Generator or None
        Source of the noise; the same seed gives the same trajectory (process noise
        and measurement noise use independent streams spawned from it).
    max_step : float
        Largest internal RK4 step [s], in (0, 5e-3]. The step used is the smaller of it and
        :func:`~.plant_model.resolved_step` of ``params`` (the plant's fastest mode
        resolved, ρ h ≤ 1: ≈ 4.6 ms for the default car, shorter for stiffer tyres, a
        lighter body or faster lags), :attr:`sub_step`; each ``step(u, dt)`` uses
        ``ceil(dt / sub_step)`` equal sub-steps inside one compiled CasADi call. Against a
        0.25-ms reference, the default's error over one 0.1-s period is below 2e-6 m/s and
        1e-7 m on the closed-loop inputs of the braking, stop-and-go and lap scenarios, at
        μ = 1 and 0.3 (tests/vehicle/test_vehicle_plant.py).
    disturbance : DisturbanceConfig, dict or None
        Wind, gusts, turbulence and friction patches (default: none, the plant exactly
        as without this argument). A dict is validated (ConfigError naming the field);
        arc-length items must be placed first (:meth:`DisturbanceConfig.on_road`).

    Notes
    -----
    The car starts at rest at the origin; call :meth:`reset` to place it.
    Commands outside the actuator ranges are saturated (|D| ≤ 1, |δ| ≤ steer_max), as
    real actuators do. The internal state (:attr:`internal_state`, names in
    :data:`INTERNAL_NAMES`) adds actuator positions and lagged load-transfer
    accelerations to the 6 body states. The disturbance input of the last step (wind,
    friction factor per wheel) is :attr:`disturbance_input`.
    """

    def __init__(self, params: PlantParams | None = None, noise: PlantNoise | None = None,
                 seed: int | np.random.Generator | None = None, max_step: float = 5e-3,
                 disturbance: DisturbanceConfig | dict | None = None):
        if not (0.0 < max_step <= 5e-3):
            raise ValueError(f"max_step must be in (0, 5e-3] s, got {max_step}")
        self.params = params if params is not None else PlantParams()
        self.noise = noise if noise is not None else PlantNoise()
        self.max_step = float(max_step)
        self.sub_step = min(self.max_step, resolved_step(self.params))
        self.disturbance = as_disturbance_config(disturbance)
        # separate streams: the true trajectory does not depend on how often one measures
        root = np.random.default_rng(seed)
        self._rng_w, self._rng_y = root.spawn(2)
        self._env = Disturbance(self.disturbance, self.params, root)  # 3rd stream if turbulent
        self._e: np.ndarray | None = None  # disturbance input of the last step
        self._w_std = np.asarray(self.noise.process_std, dtype=float)
        self._w_on = bool(self._w_std.any())
        self._y_std = np.asarray(self.noise.measurement_std, dtype=float)
        self._w = np.zeros(NW)
        self._z = np.zeros(NZ)
        self._period: dict[int, object] = {}  # this plant's own call per sub-step count
        self._steps: dict[float, tuple] = {}  # per step length: (native, call, sub-step)

    @property
    def state(self) -> np.ndarray:
        """True 6-state ``[X, Y, phi, vx, vy, omega]`` (a copy)."""
        return self._z[:NX].copy()

    @property
    def internal_state(self) -> np.ndarray:
        """Full internal state, entries named by :data:`INTERNAL_NAMES` (a copy)."""
        return self._z.copy()

    @property
    def disturbance_input(self) -> np.ndarray:
        """Disturbance input held over the last step, named by :data:`DISTURBANCE_NAMES`:
        wind (W_X, W_Y) at the CoG [m/s] and road friction factor under fl, fr, rl, rr
        [-] (a copy; calm before the first step)."""
        return np.array(CALM if self._e is None else self._e)

    def reset(self, state, u=None) -> None:
        """Place the car at ``state`` (6) with actuators at ``u`` (default [0, 0]).

        The load-transfer accelerations start at zero (car settled). Disturbances keep
        their state: the turbulence belongs to the air, not to the car.
        """
        x = check_vector("state", state, NX)
        a = np.zeros(NU) if u is None else check_vector("u", u, NU)
        self._z = np.concatenate([x, a[::-1], np.zeros(2)])

    def step(self, u, dt: float = 0.1) -> np.ndarray:
        """Hold the command ``u = [D, delta]`` for ``dt`` [s]; return the true 6-state."""
        if not (type(u) is np.ndarray and u.dtype == np.float64 and u.shape == (NU,)
                and math.isfinite(u[0]) and math.isfinite(u[1])):  # else: check, or say why
            u = check_vector("u", u, NU)
        dt = check_dt(dt)
        call = self._steps.get(dt)
        if call is None:
            call = self._step_call(dt)
        if self._w_on:
            self._w = self._w_std * self._rng_w.standard_normal(NW)
        # wind and road under the car at the step's start, held over it (as u and w are)
        self._e = self._env.sample(self._z, dt)
        native, fn, h = call
        if native:
            fn(self._z, u, self._w, self._e, h)
        else:  # through NumPy buffers: the DM conversion cost 35 of 83 µs a step
            self._z = fn(self._z, u, self._w, self._e, h)[0].copy()
        return self._z[:NX].copy()

    def _step_call(self, dt: float) -> tuple:
        """(native, call, sub-step) of a step of ``dt`` (kept for the next ones): the
        compiled period of ``n = sub_steps(dt, sub_step)`` RK4 steps of ``dt / n``."""
        n = sub_steps(dt, self.sub_step)
        fn = self._period.get(n)
        if fn is None:
            fn = self._period[n] = self._period_call(n)
        call = (isinstance(fn, _NativePeriod), fn, dt / n)
        if len(self._steps) < 256:  # a caller varying dt at every step: not without bound
            self._steps[dt] = call
        return call

    def _period_call(self, n: int):
        """The period of ``n`` sub-steps through its :class:`_NativePeriod` (``z`` in
        place), else :class:`~platoonmpc.codegen.Buffered` (a new ``z``)."""
        fn = _NativePeriod.make(self.params, n)
        return fn if fn is not None else Buffered(period_integrator(self.params, n))

    def measure(self) -> np.ndarray:
        """The 6-state with seeded Gaussian measurement noise (``noise.measurement_std``)."""
        y = self._z[:NX].copy()
        if self._y_std.any():
            y += self._y_std * self._rng_y.standard_normal(NX)
        return y


class NominalPlant:
    """Eq. (1) as a plant: the nominal model integrated by RK4 (no noise).

    Parameters
    ----------
    params : VehicleParams
        The car's nominal parameters.
    max_step : float
        Largest RK4 sub-step [s]. The default 0.05 s makes ``step(u, 0.1)`` the very
        map of ``NominalModel(params, Ts=0.1, n_sub=2)`` (zero residual for a GP); pass
        e.g. 2.5e-3 for an accurate integration of the continuous model.
    """

    def __init__(self, params: VehicleParams = PAPER_CAR, max_step: float = 0.05):
        if not (0.0 < max_step <= 0.1):
            raise ValueError(f"max_step must be in (0, 0.1] s, got {max_step}")
        self.params = params
        self.max_step = float(max_step)
        self._x = np.zeros(NX)
        self._maps: dict[float, ca.Function] = {}

    @property
    def state(self) -> np.ndarray:
        """True 6-state ``[X, Y, phi, vx, vy, omega]`` (a copy)."""
        return self._x.copy()

    def reset(self, state) -> None:
        """Place the car at the 6-state ``state``."""
        self._x = check_vector("state", state, NX)

    def step(self, u, dt: float = 0.1) -> np.ndarray:
        """Hold ``u = [D, delta]`` for ``dt`` [s] (RK4, ``ceil(dt/max_step)`` steps)."""
        u = check_vector("u", u, NU)
        dt = check_dt(dt)
        f = self._maps.get(dt)
        if f is None:
            x = ca.SX.sym("x", NX)
            us = ca.SX.sym("u", NU)
            xn = rk4_expr(lambda a, b: dynamics_expr(self.params, a, b), x, us, dt,
                          sub_steps(dt, self.max_step))
            f = self._maps[dt] = ca.Function("nominal_plant", [x, us], [xn])
        self._x = np.asarray(f(self._x, u)).ravel()
        return self._x.copy()

    def measure(self) -> np.ndarray:
        """The true 6-state (this plant has no measurement noise)."""
        return self._x.copy()


__all__ = ["Plant", "DualTrackPlant", "NominalPlant", "INTERNAL_NAMES", "DISTURBANCE_NAMES"]

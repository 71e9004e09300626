"""Compile CasADi functions to native code at run time, with a build cache.

:func:`compiled` turns a CasADi :class:`casadi.Function` into an equivalent function
backed by generated C code compiled to a shared library (``-O3``), loaded with
``casadi.external``. Builds are cached under ``$PLATOONMPC_CACHE`` (default
``~/.cache/platoonmpc/codegen``), keyed by a hash of the generated source, the
compiler command and the host CPU (what ``-march=native`` means here, :func:`host_target`:
a cache shared between machines never hands one a library built for another), so a
second run starts instantly; the first build of a process is announced once on the
``platoonmpc.codegen`` logger (the CLI prints it). Where no C compiler is found (or
compiling fails, or ``PLATOONMPC_NO_CODEGEN=1``), the original — slower, interpreted —
function is returned and a single warning says so once per process. :func:`compiled_c`
does the same for a hand-written C source (loaded with ctypes; None as the fallback), and
:func:`compiled_extension` for the source of a CPython extension module (imported).
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import importlib.machinery
import importlib.util
import logging
import os
import platform
import re
import shlex
import shutil
import subprocess
import sysconfig
import tempfile
import threading
import warnings
from pathlib import Path

import casadi as ca
import numpy as np

_LOCK = threading.Lock()
_WARNED = False
_ANNOUNCED = False
log = logging.getLogger(__name__)
_CFLAGS = ("-O3", "-fPIC", "-shared", "-march=native")


def cache_dir() -> Path:
    """Directory holding compiled libraries (created on demand)."""
    root = os.environ.get("PLATOONMPC_CACHE")
    base = Path(root) if root else Path.home() / ".cache" / "platoonmpc"
    return base / "codegen"


def find_compiler() -> str | None:
    """The C compiler to use: ``$CC`` if set and found, else cc, gcc or clang."""
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return shutil.which(name)
    return None


def _warn_once(reason: str) -> None:
    global _WARNED
    with _LOCK:
        if _WARNED:
            return
        _WARNED = True
    warnings.warn(
        f"platoonmpc: {reason}; using CasADi's interpreted functions (and NumPy for the "
        "hand-written kernels) instead of compiled C (correct, but several times slower)",
        RuntimeWarning, stacklevel=3,
    )


def compiled(fn: ca.Function) -> ca.Function:
    """Return ``fn`` compiled to native code (cached), or ``fn`` itself as fallback.

    Parameters
    ----------
    fn : casadi.Function
        Any CasADi function (SX or MX based) that supports code generation.
    """
    if os.environ.get("PLATOONMPC_NO_CODEGEN") == "1":
        _warn_once("code generation disabled by PLATOONMPC_NO_CODEGEN=1")
        return fn
    if find_compiler() is None:
        _warn_once("no C compiler found")
        return fn
    lib = _library(fn.name(), casadi_source(fn).encode())
    return fn if lib is None else ca.external(fn.name(), str(lib))


def casadi_source(fn: ca.Function) -> str:
    """The C code CasADi generates for ``fn`` (no header): what :func:`compiled` builds,
    and what hand-written kernels that call ``fn`` are appended to."""
    with tempfile.TemporaryDirectory() as tmp:
        cname = f"{fn.name()}.c"
        gen = ca.CodeGenerator(cname, {"with_header": False})
        gen.add(fn)
        cwd = os.getcwd()
        try:
            os.chdir(tmp)
            gen.generate()
        finally:
            os.chdir(cwd)
        return Path(tmp, cname).read_text()


def compiled_c(name: str, source: str) -> ctypes.CDLL | None:
    """Hand-written C ``source`` compiled to a cached shared library, loaded with ctypes.

    Same cache, compiler and flags as :func:`compiled`; None (after the same single
    warning) where :func:`compiled` would fall back to interpreted functions — the caller
    then uses its NumPy implementation of the same computation.
    """
    if os.environ.get("PLATOONMPC_NO_CODEGEN") == "1":
        _warn_once("code generation disabled by PLATOONMPC_NO_CODEGEN=1")
        return None
    lib = _library(name, source.encode())
    return None if lib is None else ctypes.CDLL(str(lib))


_NO_HEADERS_SAID = False


def compiled_extension(name: str, source: str):
    """Hand-written C ``source`` of a CPython extension module ``name`` (defining
    ``PyInit_<name>``), compiled like :func:`compiled_c` against this interpreter's headers
    (the cache key holds their path, so a library is never loaded into another Python)
    and imported; None where :func:`compiled_c` would return None, or without the headers
    (said once, as a missing compiler is: the caller keeps its NumPy path, the reference,
    which is slower).

    For kernels called with NumPy arrays that are new at every call: the buffer protocol
    gives their memory at ≈ 0.05 µs per array, where ctypes needs ≈ 1 µs (``.ctypes``).
    """
    if os.environ.get("PLATOONMPC_NO_CODEGEN") == "1":
        _warn_once("code generation disabled by PLATOONMPC_NO_CODEGEN=1")
        return None
    include = sysconfig.get_paths().get("include")
    if not include or not Path(include, "Python.h").exists():
        global _NO_HEADERS_SAID
        if not _NO_HEADERS_SAID:
            _NO_HEADERS_SAID = True
            warnings.warn(f"platoonmpc: no Python headers (Python.h) under {include!r}; the "
                          "controller's glue kernels run on their NumPy paths (the same "
                          "numbers, slower)", RuntimeWarning, stacklevel=2)
        return None
    lib = _library(name, source.encode(), (f"-I{include}",))
    if lib is None:
        return None
    loader = importlib.machinery.ExtensionFileLoader(name, str(lib))
    spec = importlib.util.spec_from_file_location(name, str(lib), loader=loader)
    module = importlib.util.module_from_spec(spec)
    loader.exec_module(module)
    return module


_ONCE: dict = {}  # name -> library or None (once tried)
_ONCE_LOCK = threading.Lock()


def compiled_c_once(name: str, source, declare=None) -> ctypes.CDLL | None:
    """:func:`compiled_c` once per process and ``name`` (thread-safe): later calls return
    the same library (or None). ``source`` is the C source or a callable returning it
    (built only on the first call); ``declare(lib)`` sets the functions' ctypes argument
    and result types once the library is loaded."""
    with _ONCE_LOCK:
        if name not in _ONCE:
            lib = compiled_c(name, source() if callable(source) else source)
            if lib is not None and declare is not None:
                declare(lib)
            _ONCE[name] = lib
        return _ONCE[name]


@functools.lru_cache(maxsize=None)
def host_target(cc: str) -> str:
    """What ``-march=native`` selects on this machine for compiler ``cc``: the target
    flags the driver passes on (GCC: ``-march=<cpu> -m<feature> ...``; Clang:
    ``-target-cpu``/``-target-feature``), else the CPU model and flags of
    ``/proc/cpuinfo``, else the machine type. Part of the build cache key."""
    flags: list[str] = []
    try:
        proc = subprocess.run([cc, "-march=native", "-###", "-x", "c", "-c", os.devnull,
                               "-o", os.devnull], capture_output=True, text=True, timeout=60)
        for line in (proc.stderr + proc.stdout).splitlines():
            try:
                toks = shlex.split(line)
            except ValueError:
                continue
            for i, tok in enumerate(toks):
                if tok in ("-target-cpu", "-target-feature") and i + 1 < len(toks):
                    flags.append(f"{tok}={toks[i + 1]}")
                elif tok.startswith("-m") and not tok.startswith("-mtune=generic"):
                    flags.append(tok)
    except (OSError, subprocess.SubprocessError):
        pass
    if any(f.startswith(("-march=", "-target-cpu=")) and not f.endswith("=native")
           for f in flags):
        return " ".join(flags)
    try:
        info = Path("/proc/cpuinfo").read_text(errors="replace").splitlines()
        keep = [ln for ln in info if ln.split(":")[0].strip() in ("model name", "flags",
                                                                   "Features", "CPU part")]
        if keep:
            return platform.machine() + "\n" + "\n".join(sorted(set(keep)))
    except OSError:
        pass
    return platform.machine()


def _library(name: str, source: bytes, flags: tuple[str, ...] = ()) -> Path | None:
    """Path of the shared library built from C ``source`` with ``_CFLAGS + flags``
    (cached); None if it cannot be built (warned once)."""
    global _ANNOUNCED
    cc = find_compiler()
    if cc is None:
        _warn_once("no C compiler found")
        return None
    cflags = _CFLAGS + flags
    command = " ".join((cc,) + cflags) + "\n" + host_target(cc)
    key = hashlib.sha256(source + command.encode()).hexdigest()[:20]
    lib = cache_dir() / f"{name}_{key}.so"
    if not lib.exists():
        with _LOCK:
            first, _ANNOUNCED = not _ANNOUNCED, True
        if first:
            log.info("compiling the controller and plant to native code (first run only; "
                     "cached in %s)", cache_dir())
        log.debug("compiling %s", name)
        lib.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=lib.parent) as tmp:
            src = Path(tmp, f"{name}.c")
            src.write_bytes(source)
            out = Path(tmp, lib.name)
            proc = subprocess.run([cc, *cflags, str(src), "-o", str(out)],
                                  capture_output=True, text=True)
            if proc.returncode != 0:
                _warn_once(f"compiling {name} failed ({proc.stderr.strip()[:200]})")
                return None
            os.replace(out, lib)  # atomic: concurrent builders never see a partial file
    return lib


class Buffered:
    """``fn`` called through persistent NumPy buffers (CasADi's buffer interface).

    Converting NumPy arrays to and from ``DM`` costs ~30 µs per call, far more than a small
    compiled evaluation (≈ 0.3 µs for the shift model). Inputs and outputs are arrays of
    shape ``(size2, size1)`` in C order (= CasADi's column-major layout; vectors are 1-D).
    ``__call__(*args)`` copies the arguments in, evaluates and returns the output arrays
    (overwritten by the next call).
    """

    def __init__(self, fn: ca.Function):
        def shape(s1, s2):
            return (s1,) if s2 == 1 else (s2, s1)
        self.fn = fn
        self.inputs = [np.zeros(shape(fn.size1_in(i), fn.size2_in(i))) for i in range(fn.n_in())]
        self.outputs = [np.zeros(shape(fn.size1_out(i), fn.size2_out(i))) for i in range(fn.n_out())]
        self._buf, self._eval = fn.buffer()
        for i, arr in enumerate(self.inputs):
            self._buf.set_arg(i, memoryview(arr))
        for i, arr in enumerate(self.outputs):
            self._buf.set_res(i, memoryview(arr))

    def __call__(self, *args) -> list[np.ndarray]:
        for dst, src in zip(self.inputs, args):
            dst[...] = src
        self._eval()
        return self.outputs

    def evaluate(self) -> list[np.ndarray]:
        """:meth:`__call__` on the inputs as they are (the caller wrote :attr:`inputs`)."""
        self._eval()
        return self.outputs


# ---------------------------------------------------------------------- direct calls
_OUT_COPY = re.compile(r"^  (?:if \(res\[\d+\]\) )?casadi_copy\((w\d+), \d+, (res\[\d+\](?:\+\d+)?)\);$")
_CALL_RES = re.compile(r"^  res1\[\d+\]=(w\d+);$")
_CALL_ARG = re.compile(r"^  arg1\[\d+\]=(w\d+);$")
_WORK = re.compile(r"\bw\d+\b")


def direct_outputs(source: str, name: str) -> tuple[str, int]:
    """The generated C of an MX function with its calls writing outputs in place.

    CasADi's code for an MX graph of function calls has each call write into the work
    vector and then copies every output from there (``casadi_copy(w…, n, res[i]+o)``):
    for the condensing ≈ 10⁵ numbers per call and the work vector's 0.3 MB in the
    caches. Here a work variable whose value (from its one writing call to the next) is
    copied to exactly one output and otherwise only read as a call's argument is that
    output's memory instead: the call writes there, the readers read there, the copy goes.
    A work variable used in any other way (inline operations, several outputs) is left as
    it was. The numbers are the same (only where they are stored changes); the result
    must then be called with *every* output pointer set (no ``NULL``: CasADi's own
    calling convention allows those, so this code is for :class:`CompiledCall` only).

    Returns the new source and the number of copies removed.
    """
    body = re.search(rf"CASADI_SYMBOL_EXPORT int {re.escape(name)}\(.*?\)\s*{{\s*return (casadi_f\d+)\(",
                     source, re.S).group(1)  # the function's body, called by its entry point
    start = source.index(f"static int {body}(")
    end = source.index("\n}\n", start)
    lines = source[start:end].split("\n")
    kind: dict[int, str] = {}
    uses: dict[str, list[int]] = {}
    other: set[str] = set()
    for i, ln in enumerate(lines[1:], 1):
        names = set(_WORK.findall(ln))
        if not names or ln.lstrip().startswith(("casadi_real", "/*")):
            continue
        for pat, k in ((_CALL_RES, "set"), (_CALL_ARG, "get"), (_OUT_COPY, "copy")):
            m = pat.match(ln)
            if m:
                kind[i] = k
                uses.setdefault(m.group(1), []).append(i)
                other |= names - {m.group(1)}
                break
        else:
            other |= names
    removed = 0
    for var, idx in uses.items():
        if var in other or kind[idx[0]] != "set":
            continue
        values: list[list[int]] = []  # each value: its writing call, then its uses
        for i in idx:
            if kind[i] == "set":
                values.append([])
            values[-1].append(i)
        for val in values:
            copies = [i for i in val if kind[i] == "copy"]
            if len(copies) != 1:
                continue
            dest = _OUT_COPY.match(lines[copies[0]]).group(2)
            for i in val:
                lines[i] = None if i == copies[0] else re.sub(rf"\b{var}\b", dest, lines[i])
            removed += 1
    return source[:start] + "\n".join(ln for ln in lines if ln is not None) + source[end:], removed


class CompiledCall:
    """A CasADi function's generated C (outputs in place, :func:`direct_outputs`), compiled
    (cached) and called through ctypes on NumPy memory bound once.

    The work vectors are the caller's, passed per call (:meth:`scratch` gives one per
    thread): controllers that run one after the other in a thread then use the same
    work memory, which stays in the caches, instead of one copy each (0.3 MB for the
    condensing). Build with :func:`compiled_call`.
    """

    def __init__(self, fn: ca.Function, lib: ctypes.CDLL):
        name = fn.name()
        self.fn, self._lib = fn, lib
        self._call = getattr(lib, name)
        self._call.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_int]
        self._call.restype = ctypes.c_int
        sizes = [ctypes.c_longlong() for _ in range(4)]
        getattr(lib, f"{name}_work")(*(ctypes.byref(s) for s in sizes))
        self.sz_arg, self.sz_res, self.sz_iw, self.sz_w = (int(s.value) for s in sizes)
        self._nnz_in = [fn.nnz_in(i) for i in range(fn.n_in())]  # SWIG calls: once
        self._nnz_out = [fn.nnz_out(i) for i in range(fn.n_out())]
        self._local = threading.local()

    def scratch(self) -> tuple[int, int]:
        """Addresses of this thread's work vectors ``(iw, w)`` for :meth:`bind`'s calls."""
        got = getattr(self._local, "work", None)
        if got is None:
            iw, w = np.zeros(max(self.sz_iw, 1), dtype=np.int64), np.zeros(max(self.sz_w, 1))
            self._local.arrays = (iw, w)
            got = self._local.work = (iw.ctypes.data, w.ctypes.data)
        return got

    def bind(self, inputs: list, outputs: list):
        """A call without arguments that evaluates the function on ``inputs`` (arrays) into
        ``outputs`` (arrays, each exactly the output's nonzeros), with this thread's
        :meth:`scratch`; raises RuntimeError if the code reports a failure."""
        fn, n_in, n_out = self.fn, self._nnz_in, self._nnz_out
        if len(inputs) != len(n_in) or len(outputs) != len(n_out):
            raise ValueError(f"{fn.name()}: {len(n_in)} inputs and {len(n_out)} outputs")
        for i, a in enumerate(inputs):
            if a.size < n_in[i] or a.dtype != np.float64 or not a.flags.c_contiguous:
                raise ValueError(f"{fn.name()}: input {i} needs {n_in[i]} contiguous floats")
        for i, a in enumerate(outputs):
            if a.size != n_out[i] or a.dtype != np.float64 or not a.flags.c_contiguous:
                raise ValueError(f"{fn.name()}: output {i} needs {n_out[i]} contiguous floats")
        arg = (ctypes.c_void_p * max(self.sz_arg, 1))(*[a.ctypes.data for a in inputs])
        res = (ctypes.c_void_p * max(self.sz_res, 1))(*[a.ctypes.data for a in outputs])
        call, scratch, name = self._call, self.scratch, fn.name()
        pa, pr = ctypes.addressof(arg), ctypes.addressof(res)

        def evaluate(_keep=(inputs, outputs, arg, res)) -> None:
            if call(pa, pr, *scratch(), 0):
                raise RuntimeError(f"{name}: the compiled code reported a failure")
        return evaluate


def compiled_call(fn: ca.Function) -> CompiledCall | None:
    """:class:`CompiledCall` of ``fn`` (an MX function of calls: :func:`direct_outputs`),
    or None where :func:`compiled` would fall back (no compiler, disabled, failed)."""
    if os.environ.get("PLATOONMPC_NO_CODEGEN") == "1":
        _warn_once("code generation disabled by PLATOONMPC_NO_CODEGEN=1")
        return None
    source, _ = direct_outputs(casadi_source(fn), fn.name())
    lib = compiled_c(f"{fn.name()}_direct", source)
    return None if lib is None else CompiledCall(fn, lib)

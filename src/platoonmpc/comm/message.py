"""The V2V broadcast: first two moments of a car's predicted planar position.

Paper Section II-A: "at each sampling instant, vehicle i broadcasts the first two moments
of its predicted planar position"; the receivers reconstruct the curvilinear progress
along the common centerline (:func:`platoonmpc.platoon.neighbour.reconstruct`). A
:class:`V2VMessage` carries the plan's means ``xy`` and planar covariances ``cov``
(the ``Σ^xy`` blocks of eq. (8)) at the nodes ``t_send + j·dt``, j = 0 … N, plus what a
receiver needs to use them: sender id, sequence number, body size, GDU regime.

Wire format, version 1 (:data:`MESSAGE_VERSION`); all little-endian, no padding,
``n = n_nodes = N + 1``:

======  =======  ========  ==========================================================
offset  size     type      field
======  =======  ========  ==========================================================
0       4        bytes     magic ``b"PV2V"``
4       1        u8        version (= 1)
5       1        u8        regime (:class:`Regime`)
6       2        u16       sender (car id, 0 = leader)
8       4        u32       seq (per-sender sequence number)
12      2        u16       n_nodes, 2 … 1000
14      2        u16       reserved, must be 0
16      8        f64       t_send [s]
24      8        f64       dt [s]
32      4        f32       length_m [m]
36      4        f32       width_m [m]
40      4        f32       formation_offset_m [m]
44      4        f32       speed_mps [m/s]
48      16 n     f64       xy: x_0, y_0, x_1, y_1, … [m]
48+16n  24 n     f64       cov: Σ_xx, Σ_xy, Σ_yy of node 0, node 1, … [m²]
48+40n  4        u32       CRC-32 (:func:`zlib.crc32`) of bytes [0, 48 + 40 n)
======  =======  ========  ==========================================================

Total :meth:`V2VMessage.nbytes` = 52 + 40 n bytes (892 for N = 20). Positions and
covariances travel as float64, so a round trip is bit exact; the body dimensions, the
formation offset and the speed travel as float32, and the constructor rounds them to
float32 so that a decoded message still compares equal to the one that was sent.
``formation_offset_m`` is how far behind its formation slot the sender means to be (the
sum of its own and the cars ahead's gaps beyond d0; 0 in formation), so that eq. (2)
stays consistent while gaps open or close; ``speed_mps`` is the sender's own speed. Decoding checks, in this order, the size of the
fixed part, the magic, the version, ``n_nodes``, the exact size, the CRC and then every
field as the constructor does; any failure is a :class:`~platoonmpc.errors.MessageError`.
A CRC-32 detects every error burst of up to 32 bits, so any corruption of a single byte
is always reported, never decoded into a different message.

Plausibility (physics, history, radar) is not judged here but by the receiving car.
"""

from __future__ import annotations

import math
import operator
import struct
import zlib
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from ..errors import MessageError
from ._native import all_finite

MESSAGE_VERSION = 1
"""Version of the wire format written by :meth:`V2VMessage.to_bytes`."""

MAGIC = b"PV2V"
MIN_NODES, MAX_NODES = 2, 1000

_HEADER = struct.Struct("<4sBBHIHHddffff")
_CRC = struct.Struct("<I")
_F32 = struct.Struct("<f")
_F8 = np.dtype("<f8")             # the wire's positions and covariances
_PER_NODE = 5 * 8                 # xy (2) and the covariance's unique entries (3), f64
_TOL = 1e-9                       # relative tolerance of the symmetry and PSD checks
_IU = (np.array([0, 0, 1]), np.array([0, 1, 1]))   # (xx, xy, yy) of a 2×2 block
_WIRE_OF_FLAT = np.array([0, 1, 3])    # (xx, xy, yy) of a block flattened to (xx, xy, yx, yy)
_FLAT_OF_WIRE = np.array([0, 1, 1, 2])  # and back
_BODY_RANGE = (1e-30, 1e30)  # a body size [m] surely inside float32's normal range


class Regime(IntEnum):
    """Operating regime of the sender under the GDU framework (paper Section IV)."""

    OPERATIONAL = 0
    DEGRADED = 1
    ACC = 2


@dataclass(frozen=True, eq=False)
class V2VMessage:
    """One car's broadcast plan: predicted planar position means and covariances.

    Parameters
    ----------
    sender : int
        Car id, 0 = leader, 0 … 65535.
    seq : int
        Per-sender sequence number, 0 … 2³² − 1.
    t_send : float
        Time [s] of the plan's node 0 (the sender's control step time t_k).
    dt : float
        Spacing [s] of the prediction nodes (the sender's T_s), > 0.
    length_m, width_m : float
        Sender body length and width [m], > 0; stored rounded to float32 (the wire
        precision, ~0.1 µm for a car).
    regime : Regime or int
        The sender's GDU regime.
    xy : array_like, shape (N + 1, 2)
        Predicted CoG position means [m] at ``t_send + j·dt``, j = 0 … N, 2 ≤ N + 1 ≤ 1000.
    cov : array_like, shape (N + 1, 2, 2)
        Their planar covariances Σ^xy [m²] (eq. (8)), symmetric to 1e-9 relative (stored
        symmetrised) and positive semi-definite (smallest eigenvalue ≥ −1e-9 × the
        block's largest entry).

    Raises
    ------
    MessageError
        Naming the first field that is out of range, of the wrong shape or non-finite.

    Notes
    -----
    Instances are immutable: ``xy`` and ``cov`` are read-only float64 copies. Equality
    is field-wise with exact array comparison; messages are not hashable.
    """

    sender: int
    seq: int
    t_send: float
    dt: float
    length_m: float
    width_m: float
    regime: Regime
    xy: np.ndarray
    cov: np.ndarray
    formation_offset_m: float = 0.0
    speed_mps: float = 0.0

    def __post_init__(self) -> None:
        put = object.__setattr__  # frozen: normalised values are set once, here
        put(self, "sender", _int_field("sender", self.sender, 0xFFFF))
        put(self, "seq", _int_field("seq", self.seq, 0xFFFFFFFF))
        try:
            put(self, "regime", Regime(self.regime))
        except (ValueError, TypeError):
            raise MessageError(f"regime: unknown value {self.regime!r} "
                               f"(known: {', '.join(f'{r.value}={r.name}' for r in Regime)})"
                               ) from None
        put(self, "t_send", _float_field("t_send", self.t_send))
        dt = _float_field("dt", self.dt)
        if not dt > 0:
            raise MessageError(f"dt: node spacing must be > 0 s, got {dt!r}")
        put(self, "dt", dt)
        put(self, "length_m", _f32_positive("length_m", self.length_m))
        put(self, "width_m", _f32_positive("width_m", self.width_m))
        put(self, "formation_offset_m", _f32_ranged("formation_offset_m",
                                                    self.formation_offset_m, -1e4, 1e4))
        put(self, "speed_mps", _f32_ranged("speed_mps", self.speed_mps, -20.0, 150.0))
        xy = _array_field("xy", self.xy)
        n = xy.shape[0] if xy.ndim >= 1 else 0
        if xy.ndim != 2 or xy.shape[1] != 2 or not MIN_NODES <= n <= MAX_NODES:
            raise MessageError(f"xy: expected shape (n_nodes, 2) with {MIN_NODES} <= n_nodes "
                               f"<= {MAX_NODES}, got {xy.shape}")
        if not np.isfinite(xy).all():
            raise MessageError(f"xy: non-finite position at node {_first_bad(xy)}")
        cov = _array_field("cov", self.cov)
        if cov.shape != (n, 2, 2):
            raise MessageError(f"cov: expected shape ({n}, 2, 2) to match xy, got {cov.shape}")
        put(self, "cov", _checked_cov(cov))
        xy.setflags(write=False)
        put(self, "xy", xy)

    # ------------------------------------------------------------------ size
    @property
    def n_nodes(self) -> int:
        """Number of prediction nodes N + 1."""
        return self.xy.shape[0]

    @staticmethod
    def nbytes(n_nodes: int) -> int:
        """Size [bytes] of an encoded message with ``n_nodes`` = N + 1 nodes."""
        return _HEADER.size + _PER_NODE * int(n_nodes) + _CRC.size

    # ------------------------------------------------------------------ bytes
    def to_bytes(self) -> bytes:
        """Encode in the wire format of the module docstring (version 1)."""
        return _pack(self.sender, self.seq, int(self.regime), self.t_send, self.dt,
                     self.length_m, self.width_m, self.formation_offset_m, self.speed_mps,
                     self.xy, self.cov)

    @classmethod
    def encode(cls, sender: int, seq: int, t_send: float, dt: float, length_m: float,
               width_m: float, regime, xy: np.ndarray, cov: np.ndarray,
               formation_offset_m: float = 0.0, speed_mps: float = 0.0) -> bytes:
        """``V2VMessage(...).to_bytes()`` without building the message: the same bytes for
        the same arguments, and the same :class:`MessageError` for invalid ones.

        A sender's per-step call. Fields the constructor would take unchanged (integers
        in range, finite numbers in range, float64 arrays of the right shapes, finite,
        exactly symmetric covariances that pass its positive semi-definite test at once)
        are checked with a few vectorised tests over the packed payload; anything else
        goes through the constructor, which normalises or names the first bad field.
        A sender without covariances passes :func:`zero_covariances` (known zero at once).
        """
        if (type(sender) is int and type(seq) is int and 0 <= sender <= 0xFFFF
                and 0 <= seq <= 0xFFFFFFFF and type(xy) is np.ndarray
                and type(cov) is np.ndarray and xy.dtype == np.float64
                and cov.dtype == np.float64 and xy.ndim == 2 and xy.shape[1] == 2
                and MIN_NODES <= xy.shape[0] <= MAX_NODES
                and cov.shape == (xy.shape[0], 2, 2)
                and _REGIME_OF.get(regime) is not None
                and _plain_scalars(t_send, dt, length_m, width_m, formation_offset_m,
                                   speed_mps)):
            zero = cov is _ZERO_COVS.get(cov.shape[0]) or not cov.view(np.uint64).any()
            # (all +0.0, the shared zero_covariances(n) at once: symmetric)
            if zero or (cov[:, 0, 1] == cov[:, 1, 0]).all():
                wire = _pack(sender, seq, int(regime), t_send, dt, length_m, width_m,
                             formation_offset_m, speed_mps, xy, cov, check=True, zero=zero)
                if wire is not None:
                    return wire
        return cls(sender, seq, t_send, dt, length_m, width_m, regime, xy, cov,
                   formation_offset_m, speed_mps).to_bytes()

    @classmethod
    def from_bytes(cls, data: bytes) -> "V2VMessage":
        """Decode and validate one message (wire format of the module docstring).

        Parameters
        ----------
        data : bytes-like
            Exactly one encoded message (``bytes``, ``bytearray`` or ``memoryview``).

        Raises
        ------
        MessageError
            Truncated or over-long input (expected vs received byte count), wrong magic,
            another version, ``n_nodes`` out of range, nonzero reserved field, CRC
            mismatch, or a field the constructor rejects (non-finite, unknown regime,
            covariance not PSD, ...).
        TypeError
            If ``data`` is not bytes-like.
        """
        buf = memoryview(data).cast("B")   # TypeError for a non-bytes-like object
        got = buf.nbytes
        if got < _HEADER.size + _CRC.size:
            raise MessageError(f"truncated V2V message: {got} bytes, the fixed part alone "
                               f"is {_HEADER.size + _CRC.size}")
        (magic, version, regime, sender, seq, n, reserved, t_send, dt, length, width, offset,
         speed) = _HEADER.unpack_from(buf)
        if magic != MAGIC:
            raise MessageError(f"not a V2V message: magic {magic!r}, expected {MAGIC!r}")
        if version != MESSAGE_VERSION:
            raise MessageError(f"V2V message version {version}, this reader understands "
                               f"version {MESSAGE_VERSION} only")
        if not MIN_NODES <= n <= MAX_NODES:
            raise MessageError(f"n_nodes: {n} outside {MIN_NODES} … {MAX_NODES}")
        want = cls.nbytes(n)
        if got != want:
            kind = "truncated" if got < want else "over-long"
            raise MessageError(f"{kind} V2V message: expected {want} bytes for {n} nodes, "
                               f"got {got}")
        end = want - _CRC.size
        (crc,) = _CRC.unpack_from(buf, end)
        actual = zlib.crc32(buf[:end])
        if crc != actual:
            raise MessageError(f"V2V message checksum mismatch: stored CRC-32 {crc:#010x}, "
                               f"computed {actual:#010x}")
        if reserved != 0:
            raise MessageError(f"reserved: must be 0 in version {MESSAGE_VERSION}, "
                               f"got {reserved}")
        if (buf[_HEADER.size + 16 * n:end].tobytes() == _zero_bytes(24 * n)
                and regime in _REGIME_OF
                and _plain_scalars(t_send, dt, length, width, offset, speed)):
            # covariances all +0.0 (no GP): finite and PSD, one shared read-only array
            # the positions read from the payload, a private copy: ``data`` may be mutable
            xy = np.ndarray((n, 2), _F8, buf, _HEADER.size).copy()
            if all_finite(xy):
                xy.setflags(write=False)
                msg = object.__new__(cls)
                msg.__dict__.update(sender=sender, seq=seq, t_send=t_send, dt=dt,
                                    length_m=length, width_m=width, regime=_REGIME_OF[regime],
                                    xy=xy, cov=zero_covariances(n), formation_offset_m=offset,
                                    speed_mps=speed)
                return msg
        arr = np.frombuffer(buf, dtype=_F8, count=5 * n, offset=_HEADER.size)
        u = arr[2 * n:].reshape(n, 3)
        # The fields as decoded are what the constructor would store when they pass its
        # tests at once (one finiteness test over the whole payload, the ranges, the
        # positive semi-definite fast path): then they are not validated a second time.
        if (regime in _REGIME_OF
                and _plain_scalars(t_send, dt, length, width, offset, speed)
                and all_finite(arr) and _wire_cov_ok(u)):
            xy = arr[:2 * n].reshape(n, 2).copy()  # private: ``data`` may be mutable
            cov = u.take(_FLAT_OF_WIRE, axis=1).reshape(n, 2, 2)
            xy.setflags(write=False)
            cov.setflags(write=False)
            msg = object.__new__(cls)
            msg.__dict__.update(sender=sender, seq=seq, t_send=t_send, dt=dt, length_m=length,
                                width_m=width, regime=_REGIME_OF[regime], xy=xy, cov=cov,
                                formation_offset_m=offset, speed_mps=speed)
            return msg
        cov = u.take(_FLAT_OF_WIRE, axis=1).reshape(n, 2, 2)
        return cls(sender, seq, t_send, dt, length, width, regime, arr[:2 * n].reshape(n, 2),
                   cov, offset, speed)  # the constructor names the first bad field

    # ------------------------------------------------------------------ equality
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, V2VMessage):
            return NotImplemented
        return (self.sender == other.sender and self.seq == other.seq
                and self.t_send == other.t_send and self.dt == other.dt
                and self.length_m == other.length_m and self.width_m == other.width_m
                and self.regime == other.regime
                and self.formation_offset_m == other.formation_offset_m
                and self.speed_mps == other.speed_mps
                and np.array_equal(self.xy, other.xy) and np.array_equal(self.cov, other.cov))

    __hash__ = None  # type: ignore[assignment]  # equality compares arrays

    def __repr__(self) -> str:
        return (f"V2VMessage(sender={self.sender}, seq={self.seq}, t_send={self.t_send!r}, "
                f"dt={self.dt!r}, regime={self.regime.name}, n_nodes={self.n_nodes})")


_NODE_NUMBERS: dict[int, np.ndarray] = {}


def node_numbers(n_nodes: int) -> np.ndarray:
    """The node numbers ``0 … n_nodes − 1`` of a plan as floats (read-only, kept: the
    abscissa of every interpolation along a received plan)."""
    nodes = _NODE_NUMBERS.get(n_nodes)
    if nodes is None:
        nodes = np.arange(n_nodes, dtype=float)
        nodes.setflags(write=False)
        _NODE_NUMBERS[n_nodes] = nodes
    return nodes


# ---------------------------------------------------------------------- wire
_REGIME_OF = {int(r): r for r in Regime}


def _pack(sender: int, seq: int, regime: int, t_send: float, dt: float, length: float,
          width: float, offset: float, speed: float, xy: np.ndarray, cov: np.ndarray, *,
          check: bool = False, zero: bool | None = None) -> bytes | None:
    """The wire bytes of validated fields (``cov`` (n, 2, 2), exactly symmetric).

    ``check``: first test the packed payload as the constructor would accept it at once
    (finite, positive semi-definite fast path); None if it does not pass. ``zero``:
    whether every entry of ``cov`` is +0.0 (None: find out).
    """
    n = xy.shape[0]
    head = _HEADER.pack(MAGIC, MESSAGE_VERSION, regime, sender, seq, n, 0, t_send, dt,
                        length, width, offset, speed)
    if zero or (zero is None and not cov.view(np.uint64).any()):
        # all +0.0 (no GP): finite, PSD, and zero bytes on the wire
        if check and not all_finite(xy):
            return None
        body = head + xy.astype("<f8", copy=False).tobytes() + _zero_bytes(24 * n)
        return body + _CRC.pack(zlib.crc32(body))
    wire_cov = cov.reshape(n, 4).take(_WIRE_OF_FLAT, axis=1)   # (xx, xy, yy) per node
    payload = np.concatenate((xy.reshape(-1), wire_cov.reshape(-1)))
    if check and not (all_finite(payload) and _wire_cov_ok(wire_cov)):
        return None
    body = head + payload.astype("<f8", copy=False).tobytes()
    return body + _CRC.pack(zlib.crc32(body))


_ZERO_BYTES: dict[int, bytes] = {}


def _zero_bytes(size: int) -> bytes:
    """``size`` zero bytes (kept: the covariance part of every message without the GP)."""
    z = _ZERO_BYTES.get(size)
    if z is None:
        z = _ZERO_BYTES[size] = bytes(size)
    return z


_ZERO_COVS: dict[int, np.ndarray] = {}


def zero_covariances(n: int) -> np.ndarray:
    """The read-only (n, 2, 2) array of +0.0 that every message decoded without
    covariances (no GP) holds as its ``cov``: one object per ``n``, so that
    ``msg.cov is zero_covariances(n)`` tells a receiver so without a pass over the array."""
    z = _ZERO_COVS.get(n)
    if z is None:
        z = _ZERO_COVS[n] = np.zeros((n, 2, 2))
        z.setflags(write=False)
    return z


def _wire_cov_ok(u: np.ndarray) -> bool:
    """:func:`_psd_at_once` of finite covariances in their wire form (n, 3) (a zero one,
    as without the GP, at once)."""
    return not u.any() or _psd_at_once(u[:, 0], u[:, 1], u[:, 2])


def _plain_scalars(t_send, dt, length, width, offset, speed) -> bool:
    """Whether the scalar fields pass the constructor's tests and are stored unchanged
    but for the float32 rounding of the last four (which the wire does too)."""
    lo, hi = _BODY_RANGE
    try:
        return (math.isfinite(t_send) and math.isfinite(dt) and dt > 0
                and lo < length < hi and lo < width < hi and -1e4 <= offset <= 1e4
                and -20.0 <= speed <= 150.0)
    except TypeError:
        return False


def _psd_at_once(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> bool:
    """The constructor's fast test of finite, exactly symmetric 2×2 blocks (xx = a,
    xy = yx = b, yy = c): ``a, c ≥ 0`` and ``a c ≥ b²``. False leaves the block to the
    tolerant :func:`_check_psd` (products that overflow come out NaN, hence False)."""
    if min(a.min(), c.min()) < 0.0:
        return False
    with np.errstate(over="ignore", invalid="ignore"):
        return bool((a * c - b * b).min() >= 0.0)


# ---------------------------------------------------------------------- validation
def _int_field(name: str, value, hi: int) -> int:
    try:
        v = operator.index(value)
    except TypeError:
        raise MessageError(f"{name}: expected an integer, got {value!r}") from None
    if not 0 <= v <= hi:
        raise MessageError(f"{name}: {v} outside 0 … {hi}")
    return v


def _float_field(name: str, value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise MessageError(f"{name}: expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise MessageError(f"{name}: non-finite value {v!r}")
    return v


def _f32_positive(name: str, value) -> float:
    v = _float_field(name, value)
    try:
        (v32,) = _F32.unpack(_F32.pack(v))
    except OverflowError:
        raise MessageError(f"{name}: {v!r} does not fit the float32 wire field") from None
    if not v32 > 0:  # also catches a tiny positive value that rounds to 0 in float32
        raise MessageError(f"{name}: body dimension must be > 0 m, got {v!r}")
    return v32


def _f32_ranged(name: str, value, lo: float, hi: float) -> float:
    v = _float_field(name, value)
    if not lo <= v <= hi:
        raise MessageError(f"{name}: {v!r} outside {lo:g} … {hi:g}")
    (v32,) = _F32.unpack(_F32.pack(v))
    return v32


def _array_field(name: str, value) -> np.ndarray:
    try:
        return np.array(value, dtype=np.float64)  # a private copy
    except (TypeError, ValueError) as err:
        raise MessageError(f"{name}: not a numeric array ({err})") from None


def _first_bad(a: np.ndarray) -> int:
    return int(np.argmin(np.isfinite(a).reshape(len(a), -1).all(axis=1)))


def _checked_cov(cov: np.ndarray) -> np.ndarray:
    """Validate (n, 2, 2) covariances; return them symmetrised and read-only."""
    flat = cov.reshape(-1, 4)                       # a view: xx, xy, yx, yy per node
    if not np.isfinite(flat).all():
        raise MessageError(f"cov: non-finite covariance at node {_first_bad(cov)}")
    a, b, b2, c = flat.T
    # The fast path accepts blocks that are exactly symmetric with a c ≥ b² (every block
    # decoded from the wire is symmetric); the tolerant checks below run only otherwise.
    if not (b == b2).all():
        _check_symmetric(cov, a, b, b2, c)
        # Only (xx, xy, yy) travel: store an exactly symmetric block so that the decoded
        # message equals this one bit for bit.
        flat[:, 1] = flat[:, 2] = np.where(b == b2, b, 0.5 * b + 0.5 * b2)
    if not _psd_at_once(a, b, c):
        _check_psd(a, b, c)
    cov.setflags(write=False)
    return cov


def _block_scale(*entries: np.ndarray) -> np.ndarray:
    """Largest entry magnitude of each block (1 for an all-zero block)."""
    scale = np.max(np.abs(np.stack(entries)), axis=0)
    return np.where(scale > 0, scale, 1.0)


def _check_symmetric(cov, a, b, b2, c) -> None:
    # Relative to each block's scale (division first, so huge entries cannot overflow).
    scale = _block_scale(a, b, b2, c)
    err = np.abs(b / scale - b2 / scale)
    if not (err <= _TOL).all():
        j = int(np.argmax(err))
        raise MessageError(f"cov: not symmetric at node {j} ({b[j]!r} vs {b2[j]!r})")


def _check_psd(a, b, c) -> None:
    scale = _block_scale(a, b, c)
    an, bn, cn = a / scale, b / scale, c / scale
    lam_min = 0.5 * (an + cn) - np.hypot(0.5 * (an - cn), bn)   # of the scaled 2×2 block
    if not (lam_min >= -_TOL).all():
        j = int(np.argmin(lam_min))
        raise MessageError(f"cov: not positive semi-definite at node {j} (smallest "
                           f"eigenvalue {lam_min[j] * scale[j]:.3g} m²)")


__all__ = ["MESSAGE_VERSION", "Regime", "V2VMessage", "all_finite", "node_numbers",
           "zero_covariances"]

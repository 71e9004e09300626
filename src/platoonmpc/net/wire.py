"""The world↔car records of the networked mode, as compact versioned bytes (no pickle).

Every record is one envelope (little-endian, no padding):

======  ====  ======  ===============================================================
offset  size  type    field
======  ====  ======  ===============================================================
0       4     bytes   magic ``b"PNET"``
4       1     u8      version (= 1, :data:`WIRE_VERSION`)
5       1     u8      kind (:class:`Kind`)
6       2     u16     car (the sender of a report or V2V record, the addressee of a tick)
8       4     u32     nonce (the car process's incarnation; 0 from the world)
12      4     i32     k, the step (−1: the plans exchanged before the start)
16      8     f64     wall: the sender's wall clock at sending [s since the epoch]
24      …     bytes   body (by kind, below)
end−4   4     u32     CRC-32 (:func:`zlib.crc32`) of everything before it
======  ====  ======  ===============================================================

Bodies. A tick (START, STEP, END, ABORT): ``t`` f64 [s], ``deadline`` f64 (wall) [s],
``flags`` u16, ``n_expect`` u16, ``n_pos`` u16, reserved u16, then in this order the
sections its flags announce: the true state (6 f64: ideal sensing, or a START), the
sensor reading (t and 3 × 6 f64), the radar return (3 f64), the lane-change start [m],
the leader's start progress [m], the senders whose step k − 1 broadcast the car must
apply before it steps (``n_expect`` u16, lockstep), and positions for a distance-aware
channel (``n_pos`` u16 ids, then ``n_pos`` × 2 f64); an ABORT's body ends with its reason
(UTF-8). A STEP report: ``flags`` u16, ``n_margin`` u16, reserved u32, the
:class:`~platoonmpc.sim.simulator.StepRecord` numbers (command 2, u 3, :data:`SCALARS`,
:data:`~platoonmpc.sim.simulator.TIMING_KEYS`; f64), then the state estimate (6 f64) and
the GP margins (2 × ``n_margin`` f64) when flagged. A FINAL report is UTF-8 JSON (the
car's counters, transitions, channel statistics: read once, at the end); a HELLO holds
the process id (u32) and a digest of the car's configuration (u64); READY is empty; a V2V record's body is the
:class:`~platoonmpc.comm.message.V2VMessage` bytes, unchanged.

Every number travels as float64, so a lockstep run carries exactly the values of the
in-process loop. Decoding checks the size, magic, version, kind, CRC and each body's
exact length; any failure is a :class:`WireError`.
"""

from __future__ import annotations

import json
import struct
import zlib
from enum import IntEnum
from typing import NamedTuple

import numpy as np

from ..errors import PlatoonMPCError
from ..estimation.radar import RadarReturn
from ..estimation.sensors import Measurement
from ..sim.simulator import TIMING_KEYS, StepRecord

__all__ = ["WIRE_VERSION", "Kind", "WireError", "Tick", "Report", "Envelope", "encode_tick",
           "encode_step", "encode_report", "encode_v2v", "decode"]

WIRE_VERSION = 1
MAGIC = b"PNET"
_ENV = struct.Struct("<4sBBHIid")
_CRC = struct.Struct("<I")
_TICK = struct.Struct("<ddHHHH")
_STEP = struct.Struct("<HHI")
_HELLO = struct.Struct("<IQ")
SCALARS = ("s0", "e_c", "e_l", "s_ref", "v_ref", "slack_max", "qp_status", "fallback",
           "tight_lane_max_m", "tight_gap_max_m", "front_s", "front_sigma", "heard",
           "regime", "gap", "est_ms")
"""The scalar fields of a StepRecord in the order they travel."""
_INTS = {"qp_status", "fallback", "heard", "regime"}
_N_NUM = 2 + 3 + len(SCALARS) + len(TIMING_KEYS)

# tick flags
F_STATE, F_MEAS, F_RADAR, F_LANE, F_S0 = 1, 2, 4, 8, 16
# step report flags
F_BROADCAST, F_XHAT, F_MARGINS = 1, 2, 4


class Kind(IntEnum):
    START = 1   # world → car: start at step k from this state
    STEP = 2    # world → car: step k
    END = 3     # world → car: the run is over (send FINAL)
    ABORT = 4   # world → car: the run failed (exit)
    HELLO = 10  # car → world: this process is up, with its controller built
    READY = 11  # car → world: started (its first broadcast is out)
    RECORD = 12  # car → world: step k's record
    FINAL = 13  # car → world: counters and statistics at the end
    V2V = 20    # car → its receivers: the broadcast of step k


_TICKS = (Kind.START, Kind.STEP, Kind.END, Kind.ABORT)


class WireError(PlatoonMPCError, ValueError):
    """Bytes that are no record of this format (truncated, corrupted, another version)."""


class Envelope(NamedTuple):
    kind: Kind
    car: int
    nonce: int
    k: int
    wall: float
    body: bytes


class Tick(NamedTuple):
    """What the world sends one car for step ``k`` (see the module notes)."""

    kind: Kind
    car: int
    k: int
    t: float
    wall: float
    deadline: float
    state: np.ndarray | None = None
    measurement: Measurement | None = None
    radar: RadarReturn | None = None
    lane_change_s: float | None = None
    s0: float | None = None
    expect: tuple[int, ...] = ()
    positions: dict | None = None
    reason: str = ""


class Report(NamedTuple):
    """What a car sends the world: HELLO (``pid``, ``digest`` of its configuration),
    READY, RECORD (``record``), FINAL (``final``, a dict)."""

    kind: Kind
    car: int
    nonce: int
    k: int
    wall: float
    record: StepRecord | None = None
    final: dict | None = None
    pid: int = 0
    digest: int = 0


def _envelope(kind: Kind, car: int, nonce: int, k: int, wall: float, body: bytes) -> bytes:
    head = _ENV.pack(MAGIC, WIRE_VERSION, int(kind), int(car), int(nonce), int(k),
                     float(wall))
    data = head + body
    return data + _CRC.pack(zlib.crc32(data))


def _f64(values) -> bytes:
    return np.ascontiguousarray(values, dtype="<f8").tobytes()


def encode_tick(kind: Kind, car: int, k: int, t: float, wall: float, deadline: float, *,
                state=None, measurement: Measurement | None = None,
                radar: RadarReturn | None = None, lane_change_s: float | None = None,
                s0: float | None = None, expect=(), positions: dict | None = None,
                reason: str = "") -> bytes:
    """A tick record (START, STEP, END or ABORT) for ``car``."""
    if kind not in _TICKS:
        raise ValueError(f"kind {kind!r} is not a tick")
    flags, parts = 0, []
    if state is not None:
        flags |= F_STATE
        parts.append(_f64(np.reshape(state, 6)))
    if measurement is not None:
        flags |= F_MEAS
        parts.append(_f64(np.concatenate([[measurement.t], measurement.values,
                                          measurement.sigma, measurement.age_s])))
    if radar is not None:
        flags |= F_RADAR
        parts.append(_f64(tuple(radar)))
    if lane_change_s is not None:
        flags |= F_LANE
        parts.append(_f64([lane_change_s]))
    if s0 is not None:
        flags |= F_S0
        parts.append(_f64([s0]))
    expect = tuple(int(j) for j in expect)
    parts.append(np.asarray(expect, "<u2").tobytes())
    ids = sorted(positions) if positions else []
    parts.append(np.asarray(ids, "<u2").tobytes())
    parts.append(_f64([c for i in ids for c in positions[i]]))
    parts.append(reason.encode())
    body = _TICK.pack(t, deadline, flags, len(expect), len(ids), 0) + b"".join(parts)
    return _envelope(kind, car, 0, k, wall, body)


def encode_step(car: int, nonce: int, k: int, wall: float, rec: StepRecord) -> bytes:
    """A RECORD report: step ``k``'s :class:`StepRecord`."""
    flags = (F_BROADCAST if rec.broadcast else 0) | (F_XHAT if rec.x_hat is not None else 0)
    n_margin = 0
    if rec.lane_margin is not None:
        flags |= F_MARGINS
        n_margin = int(np.size(rec.lane_margin))
    nums = [*np.reshape(rec.command, 2), *np.reshape(rec.u, 3),
            *(getattr(rec, f) for f in SCALARS), *(rec.timings[key] for key in TIMING_KEYS)]
    parts = [_STEP.pack(flags, n_margin, 0), _f64(nums)]
    if rec.x_hat is not None:
        parts.append(_f64(np.reshape(rec.x_hat, 6)))
    if n_margin:
        parts.append(_f64(np.concatenate([np.ravel(rec.lane_margin),
                                          np.ravel(rec.gap_margin)])))
    return _envelope(Kind.RECORD, car, nonce, k, wall, b"".join(parts))


def encode_report(kind: Kind, car: int, nonce: int, k: int, wall: float, *,
                  final: dict | None = None, pid: int = 0, digest: int = 0) -> bytes:
    """A HELLO (``pid``, ``digest``), READY or FINAL (``final``, JSON-serialisable) report."""
    if kind == Kind.HELLO:
        body = _HELLO.pack(pid, digest)
    elif kind == Kind.READY:
        body = b""
    elif kind == Kind.FINAL:
        body = json.dumps(final, allow_nan=True, separators=(",", ":")).encode()
    else:
        raise ValueError(f"kind {kind!r}: use encode_step / encode_tick / encode_v2v")
    return _envelope(kind, car, nonce, k, wall, body)


def encode_v2v(car: int, nonce: int, k: int, wall: float, payload: bytes) -> bytes:
    """Car ``car``'s broadcast of step ``k``: the V2V bytes, wrapped."""
    return _envelope(Kind.V2V, car, nonce, k, wall, bytes(payload))


def unwrap(data: bytes) -> Envelope:
    """The envelope of a record (checks size, magic, version, kind and CRC)."""
    data = bytes(data)
    if len(data) < _ENV.size + _CRC.size:
        raise WireError(f"{len(data)} bytes: shorter than an envelope "
                        f"({_ENV.size + _CRC.size})")
    magic, version, kind, car, nonce, k, wall = _ENV.unpack_from(data)
    if magic != MAGIC:
        raise WireError(f"magic {magic!r}, expected {MAGIC!r}")
    if version != WIRE_VERSION:
        raise WireError(f"wire version {version}, this reader knows {WIRE_VERSION}")
    try:
        kind = Kind(kind)
    except ValueError:
        raise WireError(f"unknown record kind {kind}") from None
    (crc,) = _CRC.unpack_from(data, len(data) - _CRC.size)
    if crc != zlib.crc32(data[:-_CRC.size]):
        raise WireError("CRC mismatch: the record is corrupted")
    return Envelope(kind, car, nonce, k, wall, data[_ENV.size:-_CRC.size])


def decode(data: bytes) -> Tick | Report | Envelope:
    """A record from its bytes: a :class:`Tick`, a :class:`Report` or (V2V) the
    :class:`Envelope` whose body is the V2V message.

    Raises
    ------
    WireError
        Naming what is wrong.
    """
    env = unwrap(data)
    if env.kind in _TICKS:
        return _tick(env)
    if env.kind == Kind.V2V:
        return env
    base = (env.kind, env.car, env.nonce, env.k, env.wall)
    if env.kind == Kind.RECORD:
        return Report(*base, record=_step(env.body))
    if env.kind == Kind.HELLO:
        _exact(env.body, _HELLO.size, "HELLO")
        pid, digest = _HELLO.unpack(env.body)
        return Report(*base, pid=pid, digest=digest)
    if env.kind == Kind.READY:
        _exact(env.body, 0, "READY")
        return Report(*base)
    try:
        final = json.loads(env.body.decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise WireError(f"FINAL: not UTF-8 JSON ({err})") from None
    if not isinstance(final, dict):
        raise WireError("FINAL: expected a JSON object")
    return Report(*base, final=final)


def _exact(body: bytes, n: int, what: str) -> None:
    if len(body) != n:
        raise WireError(f"{what}: body of {len(body)} bytes, expected {n}")


class _Reader:
    def __init__(self, body: bytes, what: str):
        self.body, self.pos, self.what = body, 0, what

    def f64(self, n: int) -> np.ndarray:
        return np.frombuffer(self._take(8 * n), "<f8").astype(float)

    def u16(self, n: int) -> np.ndarray:
        return np.frombuffer(self._take(2 * n), "<u2").astype(int)

    def rest(self) -> bytes:
        out, self.pos = self.body[self.pos:], len(self.body)
        return out

    def _take(self, n: int) -> bytes:
        if self.pos + n > len(self.body):
            raise WireError(f"{self.what}: truncated body ({len(self.body)} bytes)")
        out = self.body[self.pos:self.pos + n]
        self.pos += n
        return out


def _tick(env: Envelope) -> Tick:
    body = env.body
    if len(body) < _TICK.size:
        raise WireError(f"tick: body of {len(body)} bytes, shorter than {_TICK.size}")
    t, deadline, flags, n_expect, n_pos, _ = _TICK.unpack_from(body)
    r = _Reader(body[_TICK.size:], "tick")
    state = r.f64(6) if flags & F_STATE else None
    meas = None
    if flags & F_MEAS:
        m = r.f64(19)
        meas = Measurement(float(m[0]), m[1:7].copy(), m[7:13].copy(), m[13:19].copy())
    radar = RadarReturn(*(float(v) for v in r.f64(3))) if flags & F_RADAR else None
    lane = float(r.f64(1)[0]) if flags & F_LANE else None
    s0 = float(r.f64(1)[0]) if flags & F_S0 else None
    expect = tuple(int(j) for j in r.u16(n_expect))
    ids = r.u16(n_pos)
    xy = r.f64(2 * n_pos).reshape(n_pos, 2)
    positions = {int(i): (float(x), float(y)) for i, (x, y) in zip(ids, xy)} or None
    try:
        reason = r.rest().decode()
    except UnicodeDecodeError:
        raise WireError("tick: reason is not UTF-8") from None
    if reason and env.kind != Kind.ABORT:
        raise WireError(f"tick: {len(reason)} bytes after the last section")
    return Tick(env.kind, env.car, env.k, t, env.wall, deadline, state, meas, radar, lane,
                s0, expect, positions, reason)


def _step(body: bytes) -> StepRecord:
    if len(body) < _STEP.size:
        raise WireError(f"RECORD: body of {len(body)} bytes, shorter than {_STEP.size}")
    flags, n_margin, _ = _STEP.unpack_from(body)
    r = _Reader(body[_STEP.size:], "RECORD")
    nums = r.f64(_N_NUM)
    x_hat = r.f64(6) if flags & F_XHAT else None
    margins = r.f64(2 * n_margin) if flags & F_MARGINS else None
    if r.rest():
        raise WireError("RECORD: bytes after the last section")
    fields = {}
    for name, v in zip(SCALARS, nums[5:5 + len(SCALARS)]):
        if name in _INTS and not (np.isfinite(v) and v == int(v)):
            raise WireError(f"RECORD: {name} = {v!r} is not an integer")
        fields[name] = int(v) if name in _INTS else float(v)
    timings = {key: float(v) for key, v in zip(TIMING_KEYS, nums[5 + len(SCALARS):])}
    return StepRecord(command=nums[0:2].copy(), u=nums[2:5].copy(), timings=timings,
                      x_hat=x_hat,
                      lane_margin=None if margins is None else margins[:n_margin].copy(),
                      gap_margin=None if margins is None else margins[n_margin:].copy(),
                      broadcast=bool(flags & F_BROADCAST), **fields)

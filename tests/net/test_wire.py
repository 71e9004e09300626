"""The world↔car records: round trips are exact, malformed bytes are refused."""

import math

import numpy as np
import pytest

from platoonmpc.estimation.radar import RadarReturn
from platoonmpc.estimation.sensors import Measurement
from platoonmpc.net.keys import Keys, check_run_id
from platoonmpc.net.wire import (Kind, Report, Tick, WireError, decode, encode_report,
                                 encode_step, encode_tick, encode_v2v)
from platoonmpc.errors import ConfigError
from platoonmpc.sim.simulator import TIMING_KEYS, StepRecord

RNG = np.random.default_rng(3)


def _record(gp=True, x_hat=True):
    n = 21
    return StepRecord(command=RNG.normal(size=2), u=RNG.normal(size=3), s0=123.456, e_c=-0.01,
                      e_l=1e-7, s_ref=124.0, v_ref=22.0, slack_max=0.0, qp_status=3,
                      fallback=1, tight_lane_max_m=0.2, tight_gap_max_m=0.3,
                      front_s=math.nan, front_sigma=math.nan, heard=2, regime=2, gap=14.5,
                      est_ms=0.1, timings={k: float(RNG.random()) for k in TIMING_KEYS},
                      x_hat=RNG.normal(size=6) if x_hat else None,
                      lane_margin=RNG.random(n) if gp else None,
                      gap_margin=RNG.random(n) if gp else None, broadcast=False)


@pytest.mark.parametrize("gp,x_hat", [(True, True), (False, False)])
def test_step_record_round_trip_is_bit_exact(gp, x_hat):
    rec = _record(gp, x_hat)
    rep = decode(encode_step(4, 77, 12, 1.5e9, rec))
    assert isinstance(rep, Report) and (rep.kind, rep.car, rep.nonce, rep.k) == (Kind.RECORD, 4, 77, 12)
    out = rep.record
    for name in StepRecord._fields:
        a, b = getattr(rec, name), getattr(out, name)
        if isinstance(a, np.ndarray) or a is None:
            assert (a is None and b is None) or np.array_equal(a, b), name
        elif isinstance(a, float) and math.isnan(a):
            assert math.isnan(b), name
        else:
            assert a == b and type(a) is type(b), name


def test_tick_round_trip_with_every_section():
    meas = Measurement(0.3, RNG.normal(size=6), RNG.random(6), np.full(6, np.nan))
    data = encode_tick(Kind.STEP, 2, 7, 0.7, 1.7e9, 1.7e9 + 0.1, state=RNG.normal(size=6),
                       measurement=meas, radar=RadarReturn(13.9, -0.2, 0.01),
                       lane_change_s=250.0, s0=12.0, expect=(0, 1),
                       positions={0: (1.0, 2.0), 1: (3.0, 4.0), 2: (5.0, 6.0)})
    tick = decode(data)
    assert isinstance(tick, Tick) and (tick.kind, tick.car, tick.k, tick.t) == (Kind.STEP, 2, 7, 0.7)
    assert tick.radar == RadarReturn(13.9, -0.2, 0.01) and tick.expect == (0, 1)
    assert tick.lane_change_s == 250.0 and tick.s0 == 12.0
    assert tick.positions == {0: (1.0, 2.0), 1: (3.0, 4.0), 2: (5.0, 6.0)}
    assert tick.measurement.t == 0.3 and np.array_equal(tick.measurement.values, meas.values)
    assert np.isnan(tick.measurement.age_s).all()
    bare = decode(encode_tick(Kind.ABORT, 0, 3, 0.0, 0.0, 0.0, reason="car 2 gone"))
    assert bare.state is None and bare.radar is None and bare.reason == "car 2 gone"


def test_reports_and_v2v_round_trip():
    hello = decode(encode_report(Kind.HELLO, 1, 9, -1, 0.0, pid=1234, digest=2**63 + 5))
    assert (hello.pid, hello.digest) == (1234, 2**63 + 5)
    final = decode(encode_report(Kind.FINAL, 1, 9, 30, 0.0, final={"a": [1, 2.5], "b": {}}))
    assert final.final == {"a": [1, 2.5], "b": {}}
    env = decode(encode_v2v(3, 9, -1, 2.0, b"PV2V-bytes"))
    assert (env.kind, env.car, env.k, env.wall, env.body) == (Kind.V2V, 3, -1, 2.0, b"PV2V-bytes")


def test_malformed_bytes_are_refused_with_a_reason():
    good = encode_step(1, 2, 3, 0.0, _record())
    with pytest.raises(WireError, match="shorter than an envelope"):
        decode(good[:10])
    with pytest.raises(WireError, match="magic"):
        decode(b"XNET" + good[4:])
    with pytest.raises(WireError, match="version"):
        decode(good[:4] + b"\x09" + good[5:])
    for pos in (6, 30, len(good) - 20):  # any flipped byte: the CRC catches it
        bad = bytearray(good)
        bad[pos] ^= 0x40
        with pytest.raises(WireError):
            decode(bytes(bad))
    import zlib
    body = good[:-4][:-8]  # a truncated body with a valid CRC
    with pytest.raises(WireError, match="truncated"):
        decode(body + zlib.crc32(body).to_bytes(4, "little"))
    with pytest.raises(WireError):
        decode(b"")


def test_keys_and_run_ids():
    k = Keys("plf-speed-change-ab12")
    assert k.v2v(3) == "platoonmpc/plf-speed-change-ab12/v2v/3"
    assert k.car_of(k.car_alive(12)) == 12 and k.car_of(k.world_alive) is None
    for bad in ("", "a/b", "a*", "x" * 65):
        with pytest.raises(ConfigError, match="--run-id"):
            check_run_id(bad)

"""V2V message: validation, the documented wire layout, bit-exact round trips, and that
no byte string — random or corrupted — decodes to anything but a MessageError or a
message that re-encodes to the same bytes."""

import math
import struct
import zlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from platoonmpc.comm import MESSAGE_VERSION, Regime, V2VMessage
from platoonmpc.errors import MessageError, PlatoonMPCError


def make(n=21, **over):
    rng = np.random.default_rng(n)
    A = rng.normal(size=(n, 2, 2))
    fields = dict(sender=3, seq=70000, t_send=12.3, dt=0.1, length_m=4.75, width_m=1.8,
                  regime=Regime.DEGRADED, xy=rng.normal(scale=300.0, size=(n, 2)),
                  cov=A @ np.swapaxes(A, 1, 2))
    fields.update(over)
    return V2VMessage(**fields)


def with_crc(body: bytes) -> bytes:
    return body + struct.pack("<I", zlib.crc32(body))


# ---------------------------------------------------------------------- layout
def test_layout_matches_the_documented_offsets():
    m = make(n=5, formation_offset_m=-2.5, speed_mps=21.5)
    b = m.to_bytes()
    n = 5
    assert len(b) == V2VMessage.nbytes(n) == 52 + 40 * n
    assert b[0:4] == b"PV2V" and b[4] == MESSAGE_VERSION == 1 and b[5] == 1
    assert struct.unpack_from("<HIHH", b, 6) == (3, 70000, 5, 0)
    assert struct.unpack_from("<dd", b, 16) == (12.3, 0.1)
    assert struct.unpack_from("<ffff", b, 32) == pytest.approx((4.75, 1.8, -2.5, 21.5),
                                                               abs=1e-6)
    xy = np.frombuffer(b, "<f8", 2 * n, 48).reshape(n, 2)
    u = np.frombuffer(b, "<f8", 3 * n, 48 + 16 * n).reshape(n, 3)
    assert np.array_equal(xy, m.xy)
    assert np.array_equal(u, np.stack([m.cov[:, 0, 0], m.cov[:, 0, 1], m.cov[:, 1, 1]], 1))
    assert struct.unpack_from("<I", b, 48 + 40 * n)[0] == zlib.crc32(b[:-4])
    assert V2VMessage.nbytes(21) == 892


# ---------------------------------------------------------------------- round trip
finite = st.floats(allow_nan=False, allow_infinity=False)


@st.composite
def messages(draw):
    n = draw(st.integers(2, 60) | st.sampled_from([2, 1000]))
    xy = draw(hnp.arrays(np.float64, (n, 2), elements=finite))
    var = hnp.arrays(np.float64, n, elements=st.floats(0.0, 1e150))
    a, c = draw(var), draw(var)
    rho = draw(hnp.arrays(np.float64, n, elements=st.floats(-1.0, 1.0)))
    b = rho * np.sqrt(a) * np.sqrt(c)
    cov = np.stack([np.stack([a, b], -1), np.stack([b, c], -1)], -2)
    positive = st.floats(1e-30, 1e30)
    return V2VMessage(
        sender=draw(st.integers(0, 0xFFFF)), seq=draw(st.integers(0, 0xFFFFFFFF)),
        t_send=draw(finite), dt=draw(st.floats(1e-300, 1e300)),
        length_m=draw(positive), width_m=draw(positive),
        regime=draw(st.sampled_from(list(Regime))), xy=xy, cov=cov,
        formation_offset_m=draw(st.floats(-1e4, 1e4)), speed_mps=draw(st.floats(-20.0, 150.0)))


@settings(max_examples=150, deadline=None)
@given(m=messages())
def test_round_trip_is_bit_exact(m):
    b = m.to_bytes()
    assert len(b) == V2VMessage.nbytes(m.n_nodes)
    back = V2VMessage.from_bytes(b)
    assert back == m and back.to_bytes() == b
    assert back.xy.tobytes() == m.xy.tobytes() and back.cov.tobytes() == m.cov.tobytes()
    assert type(back.regime) is Regime and back.regime is m.regime
    assert V2VMessage.from_bytes(bytearray(b)) == m == V2VMessage.from_bytes(memoryview(b))


def test_body_dimensions_are_held_at_wire_precision():
    m = make(length_m=1.8)
    assert m.length_m == float(np.float32(1.8)) != 1.8
    assert V2VMessage.from_bytes(m.to_bytes()).length_m == m.length_m


# ---------------------------------------------------------------------- bad bytes
@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=2000))
def test_random_bytes_raise_message_error(data):
    with pytest.raises(MessageError):
        V2VMessage.from_bytes(data)


@settings(max_examples=300, deadline=None)
@given(n=st.integers(2, 30), body=st.data())
def test_random_payload_with_valid_header_and_crc_never_escapes(n, body):
    # Past the magic, version, size and CRC checks: the field validation must catch
    # everything else (NaN, unknown regime, non-PSD, ...) as a MessageError.
    head = b"PV2V" + bytes([1]) + body.draw(st.binary(min_size=1, max_size=1)) \
        + body.draw(st.binary(min_size=6, max_size=6)) + struct.pack("<H", n) \
        + body.draw(st.sampled_from([b"\0\0", b"\1\0"]))
    data = with_crc(head + body.draw(st.binary(min_size=32 + 40 * n, max_size=32 + 40 * n)))
    try:
        m = V2VMessage.from_bytes(data)
    except MessageError:
        return
    assert m.to_bytes() == data


@settings(max_examples=500, deadline=None)
@given(n=st.integers(2, 25), where=st.floats(0.0, 1.0, exclude_max=True),
       flip=st.integers(1, 255))
def test_every_single_byte_corruption_is_detected(n, where, flip):
    b = bytearray(make(n).to_bytes())
    b[int(where * len(b))] ^= flip
    with pytest.raises(MessageError):
        V2VMessage.from_bytes(bytes(b))


def test_truncated_and_over_long_name_the_byte_counts():
    b = make(n=21).to_bytes()
    for cut in range(len(b)):
        with pytest.raises(MessageError):
            V2VMessage.from_bytes(b[:cut])
    with pytest.raises(MessageError, match="truncated.*expected 892 bytes.*got 891"):
        V2VMessage.from_bytes(b[:-1])
    with pytest.raises(MessageError, match="over-long.*expected 892 bytes.*got 893"):
        V2VMessage.from_bytes(b + b"\0")
    with pytest.raises(MessageError, match="truncated.*10 bytes"):
        V2VMessage.from_bytes(b[:10])


def reencode(msg_bytes: bytes, offset: int, new: bytes) -> bytes:
    """Overwrite bytes and fix the CRC: data that are consistent but wrong."""
    body = bytearray(msg_bytes[:-4])
    body[offset:offset + len(new)] = new
    return with_crc(bytes(body))


@pytest.mark.parametrize("offset, new, match", [
    (0, b"XV2V", "magic"),
    (4, bytes([2]), "version 2"),
    (5, bytes([3]), "regime"),
    (12, struct.pack("<H", 1), "n_nodes"),
    (12, struct.pack("<H", 1001), "n_nodes"),
    (14, struct.pack("<H", 7), "reserved"),
    (16, struct.pack("<d", np.nan), "t_send"),
    (24, struct.pack("<d", 0.0), "dt"),
    (24, struct.pack("<d", -0.1), "dt"),
    (32, struct.pack("<f", np.inf), "length_m"),
    (36, struct.pack("<f", -1.8), "width_m"),
    (40, struct.pack("<f", np.nan), "formation_offset_m"),
    (40, struct.pack("<f", 2e4), "formation_offset_m"),
    (44, struct.pack("<f", 200.0), "speed_mps"),
    (48 + 16 * 3, struct.pack("<d", np.inf), "xy.*node 3"),
    (48 + 16 * 5 + 24 * 2, struct.pack("<d", np.nan), "cov.*node 2"),
    (48 + 16 * 5 + 24 * 4, struct.pack("<d", -1.0), "positive semi-definite at node 4"),
    (48 + 16 * 5 + 24 * 1 + 8, struct.pack("<d", 1e3), "positive semi-definite at node 1"),
])
def test_consistent_but_invalid_bytes_name_the_field(offset, new, match):
    b = make(n=5).to_bytes()
    with pytest.raises(MessageError, match=match):
        V2VMessage.from_bytes(reencode(b, offset, new))


def test_checksum_mismatch_is_reported():
    b = bytearray(make(n=5).to_bytes())
    b[-1] ^= 0x10
    with pytest.raises(MessageError, match="checksum"):
        V2VMessage.from_bytes(bytes(b))


def test_message_error_is_a_value_error_of_the_project():
    assert issubclass(MessageError, ValueError) and issubclass(MessageError, PlatoonMPCError)
    with pytest.raises(TypeError):
        V2VMessage.from_bytes("PV2V")  # not bytes at all: a programming error


# ---------------------------------------------------------------------- constructor
@pytest.mark.parametrize("field, value, match", [
    ("sender", -1, "sender"), ("sender", 65536, "sender"), ("sender", 1.5, "sender"),
    ("seq", 2 ** 32, "seq"), ("t_send", np.inf, "t_send"), ("t_send", "now", "t_send"),
    ("dt", 0.0, "dt"), ("dt", np.nan, "dt"), ("length_m", 0.0, "length_m"),
    ("length_m", 1e39, "length_m"), ("width_m", 1e-50, "width_m"), ("regime", 3, "regime"),
    ("xy", np.zeros((1, 2)), "xy"), ("xy", np.zeros((1001, 2)), "xy"),
    ("xy", np.zeros((21, 3)), "xy"), ("xy", np.full((21, 2), np.nan), "xy"),
    ("cov", np.zeros((20, 2, 2)), "cov"), ("cov", np.zeros((21, 2)), "cov"),
    ("cov", np.array([[[1.0, 0.5], [0.4, 1.0]]] * 21), "cov: not symmetric"),
    ("cov", np.array([[[1.0, 2.0], [2.0, 1.0]]] * 21), "cov: not positive"),
    ("cov", np.array([[[-1e-6, 0.0], [0.0, 1.0]]] * 21), "cov: not positive"),
])
def test_constructor_names_the_bad_field(field, value, match):
    with pytest.raises(MessageError, match=match):
        make(**{field: value})


def test_tolerances_are_relative_and_storage_symmetric():
    big = 1e200   # a c overflows: the tolerant check must still accept a PSD block
    cov = np.array([[[big, big * (1 - 1e-12)], [big * (1 - 1e-12 + 1e-13), big]]] * 3)
    m = make(n=3, cov=cov)
    assert np.array_equal(m.cov[:, 0, 1], m.cov[:, 1, 0])
    assert V2VMessage.from_bytes(m.to_bytes()) == m
    tiny_neg = np.array([[[1.0, 1.0], [1.0, 1.0 - 1e-12]]] * 3)   # λ_min ≈ −5e-13
    make(n=3, cov=tiny_neg)
    with pytest.raises(MessageError, match="positive"):
        make(n=3, cov=np.array([[[1.0, 1.0], [1.0, 1.0 - 1e-6]]] * 3))


def test_arrays_are_private_read_only_float64():
    xy = np.arange(42.0).reshape(21, 2)
    m = make(xy=xy)
    xy[0, 0] = -1.0
    assert m.xy[0, 0] == 0.0 and m.xy.dtype == np.float64 and m.cov.dtype == np.float64
    with pytest.raises(ValueError):
        m.xy[0, 0] = 1.0
    with pytest.raises(ValueError):
        m.cov[0, 0, 0] = 1.0
    with pytest.raises(AttributeError):
        m.seq = 1
    assert make(regime=2).regime is Regime.ACC


def test_equality_is_field_wise_and_exact():
    m = make()
    assert m == make() and not (m != make())
    assert m != make(seq=70001)
    assert m != make(regime=Regime.ACC)
    xy = m.xy.copy()
    xy[7, 1] = np.nextafter(xy[7, 1], np.inf)
    assert m != make(xy=xy)
    assert m != m.to_bytes()
    with pytest.raises(TypeError):
        hash(m)


# ---------------------------------------------------------------------- fast paths
def fields_of(m: V2VMessage) -> dict:
    return dict(sender=m.sender, seq=m.seq, t_send=m.t_send, dt=m.dt, length_m=m.length_m,
                width_m=m.width_m, regime=m.regime, xy=m.xy, cov=m.cov,
                formation_offset_m=m.formation_offset_m, speed_mps=m.speed_mps)


@pytest.mark.parametrize("n", [2, 5, 21, 1000])
@pytest.mark.parametrize("cov_kind", ["random", "zero", "asymmetric", "rank_one", "huge"])
def test_encode_gives_the_constructors_bytes(n, cov_kind):
    rng = np.random.default_rng(n)
    A = rng.normal(size=(n, 2, 2))
    cov = {"random": A @ np.swapaxes(A, 1, 2), "zero": np.zeros((n, 2, 2)),
           "rank_one": np.einsum("ni,nj->nij", A[:, 0], A[:, 0]),
           "huge": 1e200 * (A @ np.swapaxes(A, 1, 2))}.get(cov_kind)
    if cov is None:  # symmetric to rounding only: the constructor symmetrises it
        cov = A @ np.swapaxes(A, 1, 2)
        cov[:, 0, 1] *= 1.0 + 1e-13
    plan = rng.normal(scale=300.0, size=(n, 7))
    args = dict(sender=4, seq=2**32 - 1, t_send=3.3000000000000003, dt=0.1, length_m=4.75,
                width_m=1.8, regime=Regime.ACC, xy=plan[:, :2], cov=cov,
                formation_offset_m=-1.25, speed_mps=21.7)
    assert V2VMessage.encode(**args) == V2VMessage(**args).to_bytes()
    for over in ({"sender": np.int64(4)}, {"regime": 1}, {"xy": plan[:, :2].tolist()},
                 {"speed_mps": np.float32(3.1)}):
        assert V2VMessage.encode(**{**args, **over}) == V2VMessage(**{**args, **over}).to_bytes()


@pytest.mark.parametrize("over", [
    {"xy": np.full((21, 2), np.nan)}, {"cov": -np.ones((21, 2, 2))}, {"regime": 7},
    {"formation_offset_m": 2e4}, {"speed_mps": math.inf}, {"dt": 0.0}, {"length_m": 1e-50},
    {"sender": 70000}, {"seq": -1}, {"t_send": "soon"}, {"cov": np.zeros((20, 2, 2))},
])
def test_encode_rejects_what_the_constructor_rejects(over):
    args = {**fields_of(make()), **over}
    with pytest.raises(MessageError) as want:
        V2VMessage(**args)
    with pytest.raises(MessageError) as got:
        V2VMessage.encode(**args)
    assert str(got.value) == str(want.value)


@pytest.mark.parametrize("n", [2, 21])
@pytest.mark.parametrize("cov_kind", ["random", "zero", "huge", "tolerant"])
def test_decoding_without_revalidation_equals_the_constructor(n, cov_kind):
    m = make(n)
    cov = {"random": m.cov, "zero": np.zeros((n, 2, 2)), "huge": 1e200 * m.cov,
           "tolerant": np.array(m.cov)}[cov_kind]
    if cov_kind == "tolerant":  # slightly negative eigenvalue within the tolerance
        cov[:, 0, 0], cov[:, 1, 1], cov[:, 0, 1] = 1.0, 1.0, 1.0 + 1e-12
        cov[:, 1, 0] = cov[:, 0, 1]
    want = V2VMessage(**{**fields_of(m), "cov": cov})
    back = V2VMessage.from_bytes(want.to_bytes())
    assert back == want and repr(back) == repr(want)
    for name in ("t_send", "dt", "length_m", "width_m", "formation_offset_m", "speed_mps"):
        assert type(getattr(back, name)) is float
    assert type(back.sender) is int and type(back.regime) is Regime
    for a in (back.xy, back.cov):
        assert a.dtype == np.float64 and not a.flags.writeable and a.shape[0] == n
    assert back.xy.flags.c_contiguous and back.cov.flags.c_contiguous


def test_zero_covariance_decoding_tests_every_position():
    """Without the GP the decoder's fast path reads the positions straight from the
    payload: the largest finite ones decode to the constructor's message, a NaN or an
    infinity anywhere, also next to an opposite infinity, is named."""
    huge = np.full((21, 2), 1.5e308)
    huge[::2] *= -1.0
    huge[0] = 1.7e308
    args = (4, 9, 3.2, 0.1, 4.75, 1.9, 1, huge, np.zeros((21, 2, 2)))
    assert V2VMessage.from_bytes(V2VMessage(*args).to_bytes()) == V2VMessage(*args)
    good = V2VMessage(*args[:7], np.ones((21, 2)), np.zeros((21, 2, 2))).to_bytes()
    for bad in ([np.nan], [np.inf], [-np.inf], [np.inf, -np.inf]):
        wire = bytearray(good)
        for k, v in enumerate(bad):
            wire[48 + 8 * (5 + k):56 + 8 * (5 + k)] = struct.pack("<d", v)
        wire[-4:] = struct.pack("<I", zlib.crc32(wire[:-4]))
        with pytest.raises(MessageError, match="xy: non-finite position at node 2"):
            V2VMessage.from_bytes(bytes(wire))


def test_decoding_copies_out_of_a_mutable_buffer():
    m = make(5)
    buf = bytearray(m.to_bytes())
    back = V2VMessage.from_bytes(buf)
    buf[48:48 + 80] = bytes(80)
    assert back == m


def test_zero_covariance_fast_paths_give_the_constructors_bytes_and_message():
    """Without the GP every covariance is +0.0: encode and decode skip the covariance
    work; the bytes and the decoded message are those of the general path (a -0.0 entry,
    which is not the zero bytes on the wire, takes the general path)."""
    rng = np.random.default_rng(5)
    xy = rng.normal(size=(21, 7))[:, :2] * 100.0     # a strided view, as a plan's columns
    for cov in (np.zeros((21, 2, 2)), np.where(np.eye(2) > 0, -0.0, 0.0) * np.ones((21, 1, 1))):
        args = (4, 9, 3.2, 0.1, 4.75, 1.9, 1, xy, cov, 2.5, 18.0)
        wire = V2VMessage.encode(*args)
        assert wire == V2VMessage(*args).to_bytes()
        msg = V2VMessage.from_bytes(wire)
        assert msg == V2VMessage(*args)
        assert not msg.cov.flags.writeable and not msg.xy.flags.writeable
        assert np.array_equal(np.signbit(msg.cov), np.signbit(cov))
    bad = xy.copy()
    bad[3, 1] = np.nan
    with pytest.raises(MessageError, match="xy"):
        V2VMessage.encode(4, 9, 3.2, 0.1, 4.75, 1.9, 1, bad, np.zeros((21, 2, 2)))


def test_all_finite_equals_numpys_test():
    """The wire's finiteness test (comm._native.all_finite) answers as
    ``np.isfinite(a).all()``: strided views, 0-d, empty, NaN/±inf anywhere, other dtypes."""
    import numpy as np

    from platoonmpc.comm._native import all_finite

    rng = np.random.default_rng(13)
    for trial in range(2000):
        a = rng.normal(0, 1e3, (int(rng.integers(0, 25)), 7, 2))
        if a.size and trial % 3:
            a.flat[rng.integers(a.size)] = rng.choice([np.nan, np.inf, -np.inf])
        for view in (a, a[:, :3, 0], a[::2, 1:, :], a.T, a[:, 2, 1], a.reshape(-1)[:5]):
            assert all_finite(view) is bool(np.isfinite(view).all())
    for a in (np.float64(np.nan), np.float64(1.0), np.zeros(3, np.float32),
              np.array([np.inf], np.float32), np.zeros((1,) * 9)):
        assert all_finite(a) is bool(np.isfinite(a).all())

"""The wire format: round trips without pickle, refusals with a message."""

import numpy as np
import pytest

from impep.net import wire
from impep.drivers.samples import AudioBlock, ImuSample, PanTiltState, StereoFrame


def test_frame_round_trip_keeps_capture_time_and_pixels():
    rng = np.random.default_rng(0)
    left = rng.integers(0, 256, (24, 32), dtype=np.uint8)
    right = rng.integers(0, 256, (24, 32, 3), dtype=np.uint8)
    f = wire.to_frame(wire.decode(wire.encode(wire.from_frame(StereoFrame(12.25, left,
                                                                          right, 7)))))
    assert f.t == 12.25 and f.index == 7
    assert np.array_equal(f.left, left) and np.array_equal(f.right, right)
    assert f.right.shape == (24, 32, 3)


def test_imu_and_audio_round_trip_with_optional_parts():
    s = ImuSample(1.5, np.array([0, 0, 9.81]), np.array([0.1, 0, 0]), None,
                  np.array([1.0, 0, 0, 0]), 65535, 1.49)
    r = wire.to_imu(wire.decode(wire.encode(wire.from_imu(s))))
    assert r.t == 1.5 and r.t_device == 1.49 and r.counter == 65535 and r.mag is None
    assert np.array_equal(r.quat, s.quat) and np.array_equal(r.acc, s.acc)
    data = np.linspace(-1, 1, 200, dtype=np.float32).reshape(100, 2)
    b = wire.to_audio(wire.decode(wire.encode(wire.from_audio(AudioBlock(3.0, data, 44100)))))
    assert b.t == 3.0 and b.samplerate == 44100 and np.array_equal(b.data, data)
    st = wire.to_ptu_state(wire.decode(wire.encode(wire.from_ptu_state(
        PanTiltState(2.0, 0.1, -0.2, True), 3))))
    assert st == PanTiltState(2.0, 0.1, -0.2, True)


def test_big_endian_arrays_arrive_as_the_same_numbers():
    a = np.arange(6, dtype=">f8").reshape(2, 3)
    m = wire.decode(wire.encode(wire.Message("x", {}, {"a": a})))
    assert m.arrays["a"].dtype == np.dtype("<f8") and np.array_equal(m.arrays["a"], a)


def test_refusals():
    good = wire.encode(wire.Message("cmd", {"op": "halt"}, {"a": np.zeros(3)}))
    with pytest.raises(wire.WireError, match="version 9"):
        wire.decode(good[:4] + bytes([9]) + good[5:])
    with pytest.raises(wire.WireError, match="magic"):
        wire.decode(b"PK\x03\x04" + good[4:])
    with pytest.raises(wire.WireError, match="truncated"):
        wire.decode(good[:-8])
    with pytest.raises(wire.WireError, match="dtype"):
        wire.encode(wire.Message("x", {}, {"o": np.array([object()])}))
    with pytest.raises(wire.WireError, match="JSON"):
        wire.encode(wire.Message("x", {"f": object()}))
    # a header claiming an object dtype is refused before numpy sees it
    evil = good.replace(b'"<f8"', b'"|O8"')
    with pytest.raises(wire.WireError, match="not allowed"):
        wire.decode(evil)
    with pytest.raises(wire.WireError, match="too short"):
        wire.decode(b"IMP")


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from hypothesis.extra import numpy as hnp  # noqa: E402

_dtypes = st.sampled_from([np.uint8, np.int16, np.uint32, np.int64, np.float32, np.float64,
                           np.bool_])


@settings(max_examples=60, deadline=None)
@given(arrays=st.lists(_dtypes.flatmap(lambda dt: hnp.arrays(
    dt, hnp.array_shapes(min_dims=0, max_dims=4, max_side=5))), max_size=4),
       t=st.floats(allow_nan=False, allow_infinity=False))
def test_any_arrays_round_trip_bit_exact(arrays, t):
    m = wire.Message("x", {"t": t, "n": None, "s": "é"},
                     {f"a{i}": a for i, a in enumerate(arrays)})
    back = wire.decode(wire.encode(m))
    assert back.type == "x" and back.fields == {"t": t, "n": None, "s": "é"}
    for i, a in enumerate(arrays):
        b = back.arrays[f"a{i}"]
        assert b.shape == a.shape and b.dtype == a.dtype
        assert a.tobytes() == b.tobytes()


@settings(max_examples=100, deadline=None)
@given(junk=st.binary(max_size=64), cut=st.integers(0, 200))
def test_garbage_is_a_wire_error_never_something_else(junk, cut):
    good = wire.encode(wire.from_ptu_state(__import__("impep.drivers", fromlist=["x"])
                                           .PanTiltState(1.0, 0.1, 0.2, False)))
    for data in (junk, good[:cut], good[:12] + junk):
        try:
            wire.decode(data)
        except wire.WireError:
            pass

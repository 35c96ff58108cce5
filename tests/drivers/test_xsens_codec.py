"""The Xsens MT codec: golden frames, round trips, resynchronisation, fuzzing."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from impep.drivers import xsens_codec as xc
from impep.drivers.xsens_codec import MID, DataId, Decoder, Message, MTData, XsensCodecError

# Golden vectors: messages framed per Xsens MT0101P / MT0100P (each checksum verified by hand)
GOLDEN = [
    (xc.req_did(), "FA FF 00 00 01"),
    (xc.go_to_config(), "FA FF 30 00 D1"),
    (xc.ack(MID.GO_TO_CONFIG), "FA FF 31 00 D0"),
    (xc.go_to_measurement(), "FA FF 10 00 F1"),
    (xc.ack(MID.GO_TO_MEASUREMENT), "FA FF 11 00 F0"),
    (xc.req_baudrate(), "FA FF 18 00 E9"),
    (xc.set_baudrate(115200), "FA FF 18 01 02 E6"),
    (xc.error(0x04), "FA FF 42 01 04 BA"),
]


@pytest.mark.parametrize("frame,hexstr", GOLDEN)
def test_golden_frames(frame, hexstr):
    assert frame == bytes.fromhex(hexstr)
    (msg,) = xc.decode_all(frame)
    assert msg.mid == frame[2] and msg.data == frame[4:-1]


def test_set_period_100hz_is_1152_ticks():
    assert xc.period_ticks(100.0) == 1152
    assert xc.set_period(1152) == xc.encode(MID.SET_PERIOD, b"\x04\x80")


def test_extended_length_checksum_covers_length_bytes():
    data = bytes(range(256)) + bytes(44)          # 300 bytes: extended length
    frame = xc.encode(MID.MT_DATA2, data)
    assert frame[3] == 0xFF and frame[4:6] == (300).to_bytes(2, "big")
    assert sum(frame[1:]) % 256 == 0
    assert xc.decode_all(frame) == [Message(MID.MT_DATA2, data)]
    # 254 bytes still fit the short length, 255 do not
    assert xc.encode(1, bytes(254))[3] == 254
    assert xc.encode(1, bytes(255))[3] == 0xFF


def test_encode_refuses_bad_arguments():
    with pytest.raises(XsensCodecError, match="exceeds"):
        xc.encode(1, bytes(xc.MAX_DATA + 1))
    with pytest.raises(XsensCodecError, match="baud"):
        xc.set_baudrate(12345)
    with pytest.raises(XsensCodecError, match="rate"):
        xc.period_ticks(0.0)


def test_split_across_reads_byte_by_byte():
    frames = [xc.req_did(), xc.encode(MID.MT_DATA, bytes(54)), xc.encode(0x36, bytes(400))]
    stream = b"".join(frames)
    d = Decoder()
    out = []
    for b in stream:
        out += d.feed(bytes([b]))
    assert [m.mid for m in out] == [0x00, 0x32, 0x36]
    assert d.pending == 0


def test_bad_checksum_dropped_and_next_frame_found():
    good = xc.encode(MID.MT_DATA, b"\x01\x02\x03")
    bad = bytearray(good)
    bad[-1] ^= 0x55
    d = Decoder()
    out = d.feed(bytes(bad) + b"\x00\xfa\x13" + good)
    assert out == [Message(MID.MT_DATA, b"\x01\x02\x03")]
    assert d.stats.bad_checksum >= 1


def test_false_header_hiding_a_real_frame_is_flushed():
    # A header announcing 200 bytes swallows a real frame; when the line goes quiet, flush()
    # decides the header was noise and the real frame comes out.
    good = xc.req_did()
    d = Decoder()
    assert d.feed(b"\xfa\xff\x32\xc8" + good) == []
    assert d.flush() == [Message(MID.REQ_DID)]


def test_legacy_mtdata_round_trip_54_bytes():
    mode = xc.OutputMode.CALIBRATED | xc.OutputMode.ORIENTATION
    settings_ = xc.OutputSettings.SAMPLE_COUNTER
    assert xc.legacy_size(mode, settings_) == 54
    s = MTData(acc=np.array([0.1, -0.2, 9.81]), gyr=np.array([0.01, 0.02, -0.03]),
               mag=np.array([0.5, 0.0, -0.8]), quat=np.array([1.0, 0.0, 0.0, 0.0]), counter=65535)
    (m,) = xc.decode_all(xc.encode_mtdata(s, mode, settings_))
    assert len(m.data) == 54
    p = xc.parse_mtdata(m.data, mode, settings_)
    np.testing.assert_allclose(p.acc, s.acc, rtol=1e-6)
    np.testing.assert_allclose(p.gyr, s.gyr, rtol=1e-6)
    np.testing.assert_allclose(p.quat, s.quat)
    assert p.counter == 65535 and p.euler is None


@pytest.mark.parametrize("fmt", [xc.OutputSettings.ORIENT_EULER, xc.OutputSettings.ORIENT_MATRIX])
@pytest.mark.parametrize("prec", [0, xc.OutputSettings.FP1220, xc.OutputSettings.FP1632])
def test_legacy_orientation_formats_and_precisions(fmt, prec):
    mode = 0x0807 | xc.OutputMode.AUXILIARY
    st_ = fmt | prec | xc.OutputSettings.SAMPLE_COUNTER | xc.OutputSettings.NO_MAG
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    s = MTData(acc=np.array([1.5, -2.25, 9.75]), gyr=np.array([-0.5, 0.125, 3.0]),
               euler=np.radians([10.0, -20.0, 170.0]), matrix=R, counter=7, status=3,
               temperature=25.5)
    p = xc.parse_mtdata(xc.decode_all(xc.encode_mtdata(s, mode, st_))[0].data, mode, st_)
    tol = 1e-5
    np.testing.assert_allclose(p.acc, s.acc, atol=tol)
    assert p.mag is None and p.status == 3 and p.counter == 7
    assert p.temperature == pytest.approx(25.5, abs=tol)
    if fmt == xc.OutputSettings.ORIENT_EULER:
        np.testing.assert_allclose(p.euler, s.euler, atol=1e-5)
    else:
        np.testing.assert_allclose(p.matrix, R, atol=tol)


def test_legacy_wrong_size_is_a_codec_error():
    with pytest.raises(XsensCodecError, match="54"):
        xc.parse_mtdata(bytes(50), 0x0006, 0x00000001)


def test_mtdata2_round_trip_all_precisions():
    q = np.array([0.9, 0.1, -0.3, 0.2])
    q /= np.linalg.norm(q)
    items = [(DataId.PACKET_COUNTER, 65000), (DataId.SAMPLE_TIME_FINE, 12.3456),
             (DataId.QUATERNION | 3, q), (DataId.ACCELERATION, [0.1, 0.2, 9.8]),
             (DataId.RATE_OF_TURN | 1, [-1.0, 0.5, 2.0]), (DataId.MAGNETIC_FIELD | 2, [0.3, -0.4, 0.5]),
             (DataId.STATUS_WORD, 0x12345678), (0x7777, b"\x01\x02")]
    (m,) = xc.decode_all(xc.encode_mtdata2(items))
    p = xc.parse_mtdata2(m.data)
    assert p.counter == 65000 and p.status == 0x12345678
    assert p.sample_time == pytest.approx(12.3456, abs=1e-4)
    np.testing.assert_allclose(p.quat, q, atol=1e-12)
    np.testing.assert_allclose(p.acc, [0.1, 0.2, 9.8], rtol=1e-6)
    np.testing.assert_allclose(p.gyr, [-1.0, 0.5, 2.0], atol=2**-20)
    np.testing.assert_allclose(p.mag, [0.3, -0.4, 0.5], atol=1e-9)
    assert p.raw == {0x7777: b"\x01\x02"}


def test_mtdata2_truncated_item_is_a_codec_error():
    with pytest.raises(XsensCodecError, match="claims"):
        xc.parse_mtdata2(b"\x40\x20\x0c" + bytes(5))


def test_firmware_and_identity_payloads():
    assert str(xc.parse_firmware(b"\x02\x08\x01")) == "2.8.1"
    fw = xc.Firmware(1, 2, 3, 456, 789)
    assert xc.parse_firmware(xc.pack_firmware(fw)) == fw
    assert xc.parse_device_id(b"\x00\x60\x12\x34") == 0x00601234
    assert xc.parse_product_code(b"MTi-28A53G35\0\0") == "MTi-28A53G35"
    assert "data overflow" in xc.error_meaning(0x29)
    cfg = [(DataId.ACCELERATION, 100), (DataId.PACKET_COUNTER, 0xFFFF)]
    assert xc.parse_output_configuration(xc.pack_output_configuration(cfg)) == cfg


# -- fuzzing ---------------------------------------------------------------------------------

PARSERS = [lambda d: xc.parse_mtdata2(d), lambda d: xc.parse_mtdata(d, 0x0006, 1),
           lambda d: xc.parse_firmware(d), lambda d: xc.parse_device_id(d),
           lambda d: xc.parse_output_configuration(d), lambda d: xc.parse_error(d)]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=300), max_size=8))
def test_random_bytes_never_raise_and_never_hang(chunks):
    d = Decoder()
    msgs = []
    for c in chunks:
        msgs += d.feed(c)
    msgs += d.flush()
    assert d.pending <= 1
    for m in msgs:
        for parse in PARSERS:
            try:
                parse(m.data)
            except XsensCodecError:
                pass


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_parsers_raise_only_codec_errors(data):
    for parse in PARSERS:
        try:
            parse(data)
        except XsensCodecError:
            pass


frames_st = st.lists(st.tuples(st.integers(0, 255), st.binary(max_size=300)), min_size=1,
                     max_size=6)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(frames_st, st.lists(st.binary(max_size=40), min_size=7, max_size=7), st.data())
def test_frames_buried_in_noise_are_all_recovered(frames, noises, data):
    # noise without the preamble byte: it can never open a false header, so every frame must
    # come out, whatever the noise and however the stream is cut into reads
    noises = [bytes(b if b != 0xFA else 0x00 for b in n) for n in noises]
    stream = noises[0]
    for (mid, payload), noise in zip(frames, noises[1:]):
        stream += xc.encode(mid, payload) + noise
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=10)))
    d = Decoder()
    out, prev = [], 0
    for c in cuts + [len(stream)]:
        out += d.feed(stream[prev:c])
        prev = c
    out += d.flush()
    assert [(m.mid, m.data) for m in out] == [(mid, bytes(p)) for mid, p in frames]


@settings(max_examples=200, deadline=None)
@given(frames_st, st.lists(st.tuples(st.integers(0, 10**6), st.sampled_from(["cut", "flip"])),
                           max_size=3))
def test_damaged_frames_do_not_take_intact_ones_down(frames, damage):
    # Some frames are cut short or get a flipped byte (a dropped byte, line noise): the intact
    # frames must all still come out, unless the damage forged a valid frame (a checksum
    # collision, 1 in 256), which the assume() discards.
    encoded = [xc.encode(mid, p) for mid, p in frames]
    for pos, kind in damage:
        k = pos % len(encoded)
        f = bytearray(encoded[k])
        if kind == "cut":
            del f[len(f) // 2:]
        elif len(f) > 1:
            i = 1 + pos % (len(f) - 1)
            f[i] ^= 0x5A
        encoded[k] = bytes(f)
    damaged = {k for k, (mid, p) in enumerate(frames) if encoded[k] != xc.encode(mid, p)}
    out = xc.decode_all(b"".join(encoded))
    want = [(frames[k][0], bytes(frames[k][1])) for k in range(len(frames)) if k not in damaged]
    got = [(m.mid, m.data) for m in out]
    sent = {(mid, bytes(p)) for mid, p in frames}
    assume(all(g in sent for g in got))      # no frame forged by a checksum collision
    assert got == want

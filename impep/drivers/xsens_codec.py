"""Xsens MT binary protocol: framing, message encoders and MTData / MTData2 parsers. Pure.

Nothing here touches a port: bytes go in, :class:`Message` objects come out, and the encoders
return bytes. The driver (:mod:`impep.drivers.xsens`) and the emulator (:mod:`impep.fakes.xsens`)
both speak through this module.

Frame (MT Low-Level Communication Protocol, Xsens doc. MT0101P; MTi/MTx user manual MT0100P)::

    PRE BID MID LEN [EXT_HI EXT_LO] DATA… CS

PRE = 0xFA, BID = 0xFF (master), LEN = 0..254, LEN = 0xFF announces a 16-bit big-endian
extended length; CS makes the sum of every byte after PRE (BID … CS, extended length
included) ≡ 0 mod 256. All multi-byte fields are big-endian.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Iterable, Iterator

import numpy as np

PRE = 0xFA
BID = 0xFF
EXT_LEN = 0xFF
#: longest payload accepted (the MT documents cap extended messages at 2048 data bytes)
MAX_DATA = 2048


class XsensCodecError(ValueError):
    """Bytes or arguments that are not Xsens MT protocol (the codec's only error)."""


# --------------------------------------------------------------------------------------------
# Message ids (MT0101P, "Message list"; replies are id + 1)


class MID:
    """Message identifiers. Replies (acks) are the request's id + 1."""

    REQ_DID = 0x00
    DEVICE_ID = 0x01
    SET_PERIOD = 0x04
    SET_PERIOD_ACK = 0x05
    REQ_CONFIGURATION = 0x0C
    CONFIGURATION = 0x0D
    GO_TO_MEASUREMENT = 0x10
    GO_TO_MEASUREMENT_ACK = 0x11
    REQ_FW_REV = 0x12
    FIRMWARE_REV = 0x13
    SET_BAUDRATE = 0x18
    SET_BAUDRATE_ACK = 0x19
    REQ_PRODUCT_CODE = 0x1C
    PRODUCT_CODE = 0x1D
    GO_TO_CONFIG = 0x30
    GO_TO_CONFIG_ACK = 0x31
    MT_DATA = 0x32
    REQ_DATA = 0x34
    MT_DATA2 = 0x36
    WAKE_UP = 0x3E
    WAKE_UP_ACK = 0x3F
    RESET = 0x40
    RESET_ACK = 0x41
    ERROR = 0x42
    SET_OUTPUT_CONFIGURATION = 0xC0
    SET_OUTPUT_CONFIGURATION_ACK = 0xC1
    SET_OUTPUT_MODE = 0xD0
    SET_OUTPUT_MODE_ACK = 0xD1
    SET_OUTPUT_SETTINGS = 0xD2
    SET_OUTPUT_SETTINGS_ACK = 0xD3
    SET_OUTPUT_SKIP_FACTOR = 0xD4
    SET_OUTPUT_SKIP_FACTOR_ACK = 0xD5


MID_NAMES = {v: k for k, v in vars(MID).items() if not k.startswith("_")}

#: Error codes (MT0101P, "Error codes") → meaning and what to do about it.
ERROR_CODES: dict[int, str] = {
    0x03: "invalid period (the sample period is outside the unit's range)",
    0x04: "invalid or unimplemented message (this unit does not know the command)",
    0x1E: "timer overflow (period too short for the selected outputs)",
    0x20: "baud rate out of range (choose a standard rate)",
    0x21: "invalid parameter (a value in the message is out of range)",
    0x28: "device error (the unit reports an internal failure; power-cycle it)",
    0x29: "data overflow (the output does not fit the baud rate: raise the baud or lower "
          "the rate/outputs)",
    0x2A: "buffer overflow (the host reads too slowly or the output is too large)",
}


def error_meaning(code: int) -> str:
    return ERROR_CODES.get(code, f"unknown error code 0x{code:02X}")


#: Baud codes (MT0101P, SetBaudrate) → bits/s.
BAUD_CODES: dict[int, int] = {0x00: 460800, 0x01: 230400, 0x02: 115200, 0x04: 57600,
                              0x05: 38400, 0x07: 19200, 0x09: 9600, 0x80: 921600}
BAUD_TO_CODE = {v: k for k, v in BAUD_CODES.items()}

#: SetPeriod counts ticks of 1/115200 s (MT0100P): 1152 ticks → 100 Hz.
PERIOD_CLOCK_HZ = 115200.0


# --------------------------------------------------------------------------------------------
# Framing


@dataclass(frozen=True)
class Message:
    """One frame: message id and payload (bus id is always the master's, 0xFF)."""

    mid: int
    data: bytes = b""
    bid: int = BID

    @property
    def name(self) -> str:
        return MID_NAMES.get(self.mid, f"MID_0x{self.mid:02X}")

    def __repr__(self) -> str:
        return f"Message({self.name}, {self.data.hex(' ') or '-'})"


def checksum(body: bytes) -> int:
    """CS for ``body`` = BID … DATA (everything after PRE, before CS)."""
    return (-sum(body)) & 0xFF


def encode(mid: int, data: bytes = b"", bid: int = BID) -> bytes:
    """One frame. Extended length is used for payloads of 255 bytes and more."""
    if not 0 <= mid <= 0xFF:
        raise XsensCodecError(f"message id must be 0..255, got {mid!r}")
    data = bytes(data)
    if len(data) > MAX_DATA:
        raise XsensCodecError(f"payload of {len(data)} bytes exceeds the {MAX_DATA}-byte limit")
    if len(data) < EXT_LEN:
        head = bytes([bid, mid, len(data)])
    else:
        head = bytes([bid, mid, EXT_LEN]) + struct.pack(">H", len(data))
    body = head + data
    return bytes([PRE]) + body + bytes([checksum(body)])


def encode_message(msg: Message) -> bytes:
    return encode(msg.mid, msg.data, msg.bid)


@dataclass
class DecoderStats:
    frames: int = 0          # valid frames decoded
    bad_checksum: int = 0    # headers whose checksum failed (resynchronised past them)
    skipped: int = 0         # bytes thrown away while hunting for PRE BID
    bad_length: int = 0      # headers announcing an impossible length


@dataclass
class Decoder:
    """Incremental frame decoder: :meth:`feed` bytes as they arrive, get whole messages.

    Frames may arrive split across any number of reads; garbage between frames is skipped; a
    frame whose checksum fails is dropped and the hunt for PRE BID resumes one byte after its
    preamble, so a real frame hidden behind a false header is still found. Never raises on
    input bytes; counts what it threw away in :attr:`stats`.
    """

    max_data: int = MAX_DATA
    stats: DecoderStats = field(default_factory=DecoderStats)
    _buf: bytearray = field(default_factory=bytearray)

    @property
    def pending(self) -> int:
        """Bytes held, waiting for the rest of a frame."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[Message]:
        """Add received bytes; return the messages completed by them, in order."""
        self._buf += data
        return list(self._drain())

    def flush(self) -> list[Message]:
        """The stream went quiet: a header still waiting for its bytes was noise.

        Drops that header's preamble, rescans what is held and returns any frame found.
        Call it after an idle period (the driver does, on a read timeout).
        """
        out: list[Message] = []
        while len(self._buf) >= 2:
            i = self._find_header(0)
            if i < 0:
                break
            if i > 0:
                self.stats.skipped += i
                del self._buf[:i]
            before = len(self._buf)
            out += list(self._drain())
            if len(self._buf) == before and self._buf:   # still waiting: the header is noise
                self.stats.skipped += 1
                del self._buf[:1]
        return out

    def reset(self) -> None:
        self._buf.clear()

    def _find_header(self, start: int) -> int:
        buf = self._buf
        i = buf.find(PRE, start)
        while i >= 0:
            if i + 1 >= len(buf):
                return i          # a PRE at the very end: keep it, BID may follow
            if buf[i + 1] == BID:
                return i
            i = buf.find(PRE, i + 1)
        return -1

    def _drain(self) -> Iterator[Message]:
        buf = self._buf
        while True:
            i = self._find_header(0)
            if i < 0:
                self.stats.skipped += len(buf)
                buf.clear()
                return
            if i > 0:
                self.stats.skipped += i
                del buf[:i]
            if len(buf) < 4:
                return
            n = buf[3]
            head = 4
            if n == EXT_LEN:
                if len(buf) < 6:
                    return
                n = (buf[4] << 8) | buf[5]
                head = 6
                if n > self.max_data:
                    self.stats.bad_length += 1
                    del buf[:1]
                    continue
            total = head + n + 1
            if len(buf) < total:
                return
            if sum(buf[1:total]) & 0xFF:
                self.stats.bad_checksum += 1
                del buf[:1]          # resync one byte past this preamble
                continue
            msg = Message(buf[2], bytes(buf[head:head + n]), buf[1])
            del buf[:total]
            self.stats.frames += 1
            yield msg


def decode_all(data: bytes) -> list[Message]:
    """Every frame in a complete byte string (a convenience for tests and replays)."""
    d = Decoder()
    return d.feed(data) + d.flush()


# --------------------------------------------------------------------------------------------
# Encoders for the messages the driver and the emulator exchange


def go_to_config() -> bytes:
    return encode(MID.GO_TO_CONFIG)


def go_to_measurement() -> bytes:
    return encode(MID.GO_TO_MEASUREMENT)


def wake_up() -> bytes:
    return encode(MID.WAKE_UP)


def wake_up_ack() -> bytes:
    return encode(MID.WAKE_UP_ACK)


def req_did() -> bytes:
    return encode(MID.REQ_DID)


def req_product_code() -> bytes:
    return encode(MID.REQ_PRODUCT_CODE)


def req_fw_rev() -> bytes:
    return encode(MID.REQ_FW_REV)


def req_data() -> bytes:
    return encode(MID.REQ_DATA)


def reset() -> bytes:
    return encode(MID.RESET)


def req_baudrate() -> bytes:
    return encode(MID.SET_BAUDRATE)


def set_baudrate(baud: int) -> bytes:
    """SetBaudrate with the code of ``baud`` bits/s (takes effect after a Reset)."""
    if baud not in BAUD_TO_CODE:
        raise XsensCodecError(f"baud rate {baud} is not one the MT supports; use one of "
                              f"{sorted(BAUD_TO_CODE)}")
    return encode(MID.SET_BAUDRATE, bytes([BAUD_TO_CODE[baud]]))


def period_ticks(rate_hz: float) -> int:
    """SetPeriod value for an output rate (Hz): ticks of 1/115200 s."""
    if not (rate_hz > 0 and np.isfinite(rate_hz)):
        raise XsensCodecError(f"output rate must be a positive number of Hz, got {rate_hz!r}")
    ticks = int(round(PERIOD_CLOCK_HZ / rate_hz))
    if not 1 <= ticks <= 0xFFFF:
        raise XsensCodecError(f"output rate {rate_hz} Hz gives a period of {ticks} ticks, "
                              f"outside 1..65535")
    return ticks


def set_period(ticks: int) -> bytes:
    return encode(MID.SET_PERIOD, struct.pack(">H", ticks))


def set_output_mode(mode: int) -> bytes:
    return encode(MID.SET_OUTPUT_MODE, struct.pack(">H", mode))


def set_output_settings(settings: int) -> bytes:
    return encode(MID.SET_OUTPUT_SETTINGS, struct.pack(">I", settings))


def set_output_skip_factor(skip: int) -> bytes:
    return encode(MID.SET_OUTPUT_SKIP_FACTOR, struct.pack(">H", skip))


def set_output_configuration(items: Iterable[tuple[int, int]]) -> bytes:
    """SetOutputConfiguration (MTData2 units): [(data id, frequency Hz)]; 0xFFFF = every packet."""
    return encode(MID.SET_OUTPUT_CONFIGURATION, pack_output_configuration(items))


def pack_output_configuration(items: Iterable[tuple[int, int]]) -> bytes:
    out = b""
    for did, freq in items:
        if not (0 <= did <= 0xFFFF and 0 <= freq <= 0xFFFF):
            raise XsensCodecError(f"output configuration entry ({did!r}, {freq!r}) must be two "
                                  f"uint16")
        out += struct.pack(">HH", did, freq)
    return out


def parse_output_configuration(data: bytes) -> list[tuple[int, int]]:
    if len(data) % 4:
        raise XsensCodecError(f"output configuration of {len(data)} bytes is not a multiple of 4")
    return [struct.unpack_from(">HH", data, i) for i in range(0, len(data), 4)]


def error(code: int) -> bytes:
    return encode(MID.ERROR, bytes([code & 0xFF]))


def ack(request_mid: int, data: bytes = b"") -> bytes:
    """The reply to a request: id + 1."""
    return encode((request_mid + 1) & 0xFF, data)


# -- identification payloads


@dataclass(frozen=True)
class Firmware:
    major: int
    minor: int
    revision: int
    build: int | None = None
    scm: int | None = None

    def __str__(self) -> str:
        s = f"{self.major}.{self.minor}.{self.revision}"
        return s + (f" build {self.build}" if self.build is not None else "")


def pack_firmware(fw: Firmware) -> bytes:
    out = bytes([fw.major, fw.minor, fw.revision])
    if fw.build is not None:
        out += struct.pack(">II", fw.build, fw.scm or 0)
    return out


def parse_firmware(data: bytes) -> Firmware:
    """FirmwareRev: 3 bytes (major, minor, rev) on old units, 11 with build and SCM on newer."""
    if len(data) == 3:
        return Firmware(*data)
    if len(data) == 11:
        b, s = struct.unpack_from(">II", data, 3)
        return Firmware(data[0], data[1], data[2], b, s)
    raise XsensCodecError(f"FirmwareRev of {len(data)} bytes; expected 3 or 11")


def parse_device_id(data: bytes) -> int:
    if len(data) not in (4, 8):
        raise XsensCodecError(f"DeviceID of {len(data)} bytes; expected 4 (or 8)")
    return int.from_bytes(data, "big")


def parse_product_code(data: bytes) -> str:
    return data.rstrip(b"\0 ").decode("ascii", errors="replace")


def parse_error(data: bytes) -> int:
    if len(data) < 1:
        raise XsensCodecError("Error message without a code")
    return data[0]


# --------------------------------------------------------------------------------------------
# Legacy MTData (0x32): the MTi/MTx of MT0100P


class OutputMode:
    """SetOutputMode bits (MT0100P)."""

    TEMPERATURE = 0x0001
    CALIBRATED = 0x0002
    ORIENTATION = 0x0004
    AUXILIARY = 0x0008
    STATUS = 0x0800
    RAW = 0x4000


class OutputSettings:
    """SetOutputSettings bits (MT0100P)."""

    SAMPLE_COUNTER = 0x00000001
    ORIENT_QUATERNION = 0x00000000
    ORIENT_EULER = 0x00000004
    ORIENT_MATRIX = 0x00000008
    NO_ACC = 0x00000010
    NO_GYR = 0x00000020
    NO_MAG = 0x00000040
    FP1220 = 0x00000100
    FP1632 = 0x00000200
    NED = 0x80000000


@dataclass(frozen=True)
class MTData:
    """One decoded data message, legacy or MTData2, SI units.

    acc (3,) m/s², gyr (3,) rad/s, mag (3,) earth-field units, quat (4,) w x y z, euler (3,)
    roll, pitch, yaw (rad), matrix (3, 3), counter (uint16), sample_time (s, MTData2's
    SampleTimeFine), status, temperature (°C); any may be None when not in the output.
    """

    acc: np.ndarray | None = None
    gyr: np.ndarray | None = None
    mag: np.ndarray | None = None
    quat: np.ndarray | None = None
    euler: np.ndarray | None = None
    matrix: np.ndarray | None = None
    counter: int | None = None
    sample_time: float | None = None
    status: int | None = None
    temperature: float | None = None
    raw: dict[int, bytes] | None = None


def _real_size(precision: int) -> int:
    return {0: 4, 1: 4, 2: 6, 3: 8}[precision]


def _pack_reals(values: np.ndarray, precision: int) -> bytes:
    v = np.asarray(values, dtype=float).ravel()
    if precision == 0:
        return struct.pack(f">{len(v)}f", *v)
    if precision == 3:
        return struct.pack(f">{len(v)}d", *v)
    if precision == 1:
        ints = np.clip(np.round(v * 2**20), -2**31, 2**31 - 1).astype(np.int64)
        return struct.pack(f">{len(v)}i", *ints)
    # Fp16.32: 32-bit fraction first, then the signed 16-bit integer part (MT0101P)
    out = b""
    for x in v:
        fixed = int(np.clip(np.round(x * 2**32), -2**47, 2**47 - 1))
        out += struct.pack(">Ih", fixed & 0xFFFFFFFF, fixed >> 32)
    return out


def _unpack_reals(data: bytes, off: int, n: int, precision: int) -> np.ndarray:
    if precision == 0:
        return np.array(struct.unpack_from(f">{n}f", data, off), dtype=float)
    if precision == 3:
        return np.array(struct.unpack_from(f">{n}d", data, off), dtype=float)
    if precision == 1:
        return np.array(struct.unpack_from(f">{n}i", data, off), dtype=float) / 2**20
    out = np.empty(n)
    for k in range(n):
        frac, whole = struct.unpack_from(">Ih", data, off + 6 * k)
        out[k] = ((whole << 32) | frac) / 2**32
    return out


def legacy_layout(mode: int, settings: int) -> list[tuple[str, int]]:
    """The blocks of a legacy MTData payload, in wire order: [(name, n values)]."""
    if mode & OutputMode.RAW:
        if mode != OutputMode.RAW:
            raise XsensCodecError("raw output mode 0x4000 must be selected alone")
        return [("raw", 10)]
    blocks: list[tuple[str, int]] = []
    if mode & OutputMode.TEMPERATURE:
        blocks.append(("temperature", 1))
    if mode & OutputMode.CALIBRATED:
        for name, bit in (("acc", OutputSettings.NO_ACC), ("gyr", OutputSettings.NO_GYR),
                          ("mag", OutputSettings.NO_MAG)):
            if not settings & bit:
                blocks.append((name, 3))
    if mode & OutputMode.ORIENTATION:
        fmt = (settings >> 2) & 0x3
        if fmt == 3:
            raise XsensCodecError("orientation format bits 3-2 = 11 are reserved")
        blocks.append({0: ("quat", 4), 1: ("euler", 3), 2: ("matrix", 9)}[fmt])
    if mode & OutputMode.AUXILIARY:
        blocks.append(("aux", 2))
    if mode & OutputMode.STATUS:
        blocks.append(("status", 1))
    if (settings & 0x3) == 1:
        blocks.append(("counter", 1))
    return blocks


def legacy_precision(settings: int) -> int:
    """0 float32, 1 Fp12.20, 2 Fp16.32 (output settings bits 9-8)."""
    p = (settings >> 8) & 0x3
    if p == 3:
        raise XsensCodecError("data format bits 9-8 = 11 are reserved")
    return p


def legacy_size(mode: int, settings: int) -> int:
    """Payload bytes of a legacy MTData message for this mode and settings."""
    rs = _real_size(legacy_precision(settings))
    size = 0
    for name, n in legacy_layout(mode, settings):
        size += {"raw": 20, "aux": 4, "status": 1, "counter": 2}.get(name, n * rs)
    return size


def encode_mtdata(sample: MTData, mode: int, settings: int) -> bytes:
    """Legacy MTData frame for this mode/settings (emulator side). Blocks must be present."""
    prec = legacy_precision(settings)
    out = b""
    for name, n in legacy_layout(mode, settings):
        if name == "counter":
            out += struct.pack(">H", (sample.counter or 0) & 0xFFFF)
        elif name == "status":
            out += bytes([(sample.status or 0) & 0xFF])
        elif name == "aux":
            out += struct.pack(">HH", 0, 0)
        elif name == "raw":
            out += bytes(20)
        else:
            value = getattr(sample, name)
            if value is None:
                raise XsensCodecError(f"output mode asks for {name} but the sample has none")
            if name == "euler":
                value = np.degrees(value)
            elif name == "matrix":
                value = np.asarray(value, dtype=float).T     # column by column on the wire
            out += _pack_reals(np.asarray(value).ravel()[:n], prec)
    return encode(MID.MT_DATA, out)


def parse_mtdata(data: bytes, mode: int, settings: int) -> MTData:
    """Decode a legacy MTData payload for the configured output mode and settings."""
    expected = legacy_size(mode, settings)
    if len(data) != expected:
        raise XsensCodecError(f"MTData of {len(data)} bytes, but output mode 0x{mode:04X} / "
                              f"settings 0x{settings:08X} make {expected}")
    prec = legacy_precision(settings)
    rs = _real_size(prec)
    off = 0
    fields: dict[str, object] = {}
    for name, n in legacy_layout(mode, settings):
        if name == "counter":
            fields["counter"] = struct.unpack_from(">H", data, off)[0]
            off += 2
        elif name == "status":
            fields["status"] = data[off]
            off += 1
        elif name == "aux":
            off += 4
        elif name == "raw":
            fields["raw"] = {0: bytes(data[off:off + 20])}
            off += 20
        else:
            v = _unpack_reals(data, off, n, prec)
            off += n * rs
            if name == "temperature":
                fields["temperature"] = float(v[0])
            elif name == "euler":
                fields["euler"] = np.radians(v)
            elif name == "matrix":
                # sent as a b c … i of [[a d g], [b e h], [c f i]]: column by column (MT0100P)
                fields["matrix"] = v.reshape(3, 3).T
            else:
                fields[name] = v
    return MTData(**fields)  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------------
# MTData2 (0x36): newer units (MTi 10/100/600 series, MT Low-Level Communication Protocol)


class DataId:
    """MTData2 data identifiers (group | type; precision in bits 1-0, coordinates in 3-2)."""

    TEMPERATURE = 0x0810
    PACKET_COUNTER = 0x1020
    SAMPLE_TIME_FINE = 0x1060
    QUATERNION = 0x2010
    ROTATION_MATRIX = 0x2020
    EULER_ANGLES = 0x2030
    ACCELERATION = 0x4020
    RATE_OF_TURN = 0x8020
    MAGNETIC_FIELD = 0xC020
    STATUS_WORD = 0xE020

    PRECISION_MASK = 0x0003
    COORD_MASK = 0x000C
    #: "every packet" frequency for counters and time stamps
    EVERY = 0xFFFF


_REAL_IDS = {DataId.TEMPERATURE: ("temperature", 1), DataId.QUATERNION: ("quat", 4),
             DataId.ROTATION_MATRIX: ("matrix", 9), DataId.EULER_ANGLES: ("euler", 3),
             DataId.ACCELERATION: ("acc", 3), DataId.RATE_OF_TURN: ("gyr", 3),
             DataId.MAGNETIC_FIELD: ("mag", 3)}
_INT_IDS = {DataId.PACKET_COUNTER: ("counter", ">H"), DataId.SAMPLE_TIME_FINE: ("sample_time", ">I"),
            DataId.STATUS_WORD: ("status", ">I")}


def base_id(did: int) -> int:
    """The data id without its precision and coordinate bits."""
    return did & ~(DataId.PRECISION_MASK | DataId.COORD_MASK) & 0xFFFF


def encode_mtdata2(items: Iterable[tuple[int, object]]) -> bytes:
    """MTData2 frame from [(data id with precision bits, value)] (emulator side)."""
    out = b""
    for did, value in items:
        base = base_id(did)
        if base in _INT_IDS:
            fmt = _INT_IDS[base][1]
            if base == DataId.SAMPLE_TIME_FINE:
                value = int(round(float(value) * 1e4)) & 0xFFFFFFFF   # 0.1 ms ticks
            payload = struct.pack(fmt, int(value) & (0xFFFF if fmt == ">H" else 0xFFFFFFFF))
        elif base in _REAL_IDS:
            v = np.asarray(value, dtype=float)
            if base == DataId.EULER_ANGLES:
                v = np.degrees(v)
            if base == DataId.ROTATION_MATRIX:
                v = v.T          # column-major on the wire, as in legacy MTData
            payload = _pack_reals(v, did & DataId.PRECISION_MASK)
        else:
            payload = bytes(value)  # type: ignore[arg-type]
        if len(payload) > 0xFF:
            raise XsensCodecError(f"MTData2 item 0x{did:04X} of {len(payload)} bytes > 255")
        out += struct.pack(">HB", did, len(payload)) + payload
    return encode(MID.MT_DATA2, out)


def parse_mtdata2(data: bytes) -> MTData:
    """Decode an MTData2 payload: repeated [data id u16][size u8][data]."""
    fields: dict[str, object] = {}
    raw: dict[int, bytes] = {}
    off = 0
    while off < len(data):
        if off + 3 > len(data):
            raise XsensCodecError(f"MTData2 item header cut off at byte {off} of {len(data)}")
        did, size = struct.unpack_from(">HB", data, off)
        off += 3
        if off + size > len(data):
            raise XsensCodecError(f"MTData2 item 0x{did:04X} claims {size} bytes, "
                                  f"{len(data) - off} left")
        chunk = data[off:off + size]
        off += size
        base = base_id(did)
        if base in _INT_IDS:
            name, fmt = _INT_IDS[base]
            if size != struct.calcsize(fmt):
                raise XsensCodecError(f"MTData2 item 0x{did:04X} has {size} bytes, expected "
                                      f"{struct.calcsize(fmt)}")
            v = struct.unpack(fmt, chunk)[0]
            fields[name] = v * 1e-4 if base == DataId.SAMPLE_TIME_FINE else v
        elif base in _REAL_IDS:
            name, n = _REAL_IDS[base]
            prec = did & DataId.PRECISION_MASK
            if size != n * _real_size(prec):
                raise XsensCodecError(f"MTData2 item 0x{did:04X} has {size} bytes, expected "
                                      f"{n * _real_size(prec)} for precision {prec}")
            v = _unpack_reals(chunk, 0, n, prec)
            if name == "temperature":
                fields[name] = float(v[0])
            elif name == "euler":
                fields[name] = np.radians(v)
            elif name == "matrix":
                fields[name] = v.reshape(3, 3).T
            else:
                fields[name] = v
        else:
            raw[did] = bytes(chunk)
    if raw:
        fields["raw"] = raw
    return MTData(**fields)  # type: ignore[arg-type]

"""The wire format of served devices (``impep-run --serve``, :mod:`impep.net.client`).

A pure codec: :func:`encode` turns a :class:`Message` into bytes, :func:`decode` turns bytes
back into a :class:`Message`; nothing here touches the network. No pickle: the only things a
peer can make this module build are JSON scalars and numpy arrays of a few plain dtypes, so a
hostile or corrupt payload gives a :class:`WireError`, never code execution.

Layout (version 1, every integer little-endian)::

    offset  size  field
    0       4     magic b"IMPW"
    4       1     version (1)
    5       1     flags (0; reserved)
    6       2     reserved (0)
    8       4     H = length of the JSON header in bytes
    12      H     JSON header, UTF-8:
                    {"type": str, "fields": {str: JSON value},
                     "arrays": [[name, dtype, shape, nbytes], ...]}
    ...     pad   zero bytes up to a multiple of 8
    ...           each array's raw C-order bytes in header order, each padded to 8

``dtype`` is one of :data:`DTYPES` (numpy's ``dtype.str``, little-endian). Message types and
their fields (times in seconds on the **capturing machine's clock**, angles in radians):

===============  ===========================================  ==============================
type             fields                                       arrays
===============  ===========================================  ==============================
``stereo``       t, index                                     left, right (H, W[, 3]) uint8
``imu``          t, counter, t_device                         acc, gyr (3,); mag, quat opt.
``audio``        t, samplerate                                data (n, 2) float32
``ptu_state``    t, pan, tilt, moving, watchdog_halts         –
``alive``        t, seq, devices, failed, heartbeat_timeout   –
``heartbeat``    client, t                                    –
``cmd``          op, client, and the op's arguments           signal (playrec only)
``reply``        ok, result | error, message                  data (playrec only)
===============  ===========================================  ==============================

Stream messages (``stereo``, ``imu``, ``audio``) also carry ``t_pub``: the host's
``time.monotonic()`` when it published them (diagnostics; comparable only on one machine).
A receiver ignores fields it does not know, and refuses any other version with a message
naming both, so a host and a client of different impep versions fail loudly instead of
misreading each other.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from impep.drivers.samples import AudioBlock, ImuSample, PanTiltState, StereoFrame

MAGIC = b"IMPW"
VERSION = 1
_PREAMBLE = struct.Struct("<4sBBHI")
#: the dtypes an array on the wire may have (numpy ``dtype.str``)
DTYPES = frozenset({"|u1", "|i1", "|b1", "<u2", "<i2", "<u4", "<i4", "<u8", "<i8",
                    "<f4", "<f8"})
#: refuse headers and arrays larger than this (a corrupt length must not allocate gigabytes)
MAX_HEADER = 1 << 20
MAX_ARRAY_DIMS = 4


class WireError(ValueError):
    """Bytes that are not a message of this wire format (the text says what is wrong)."""


@dataclass
class Message:
    """One message: a type, JSON-able ``fields`` and named numpy ``arrays``."""

    type: str
    fields: dict[str, Any] = field(default_factory=dict)
    arrays: dict[str, np.ndarray] = field(default_factory=dict)

    def get(self, key: str, default: Any = None) -> Any:
        return self.fields.get(key, default)


def _pad(n: int) -> int:
    return (-n) % 8


def encode(msg: Message) -> bytes:
    """The bytes of ``msg``. Arrays are sent little-endian, C-order; a dtype outside
    :data:`DTYPES` (object, strings, big-endian structured …) raises :class:`WireError`."""
    if not isinstance(msg.type, str) or not msg.type:
        raise WireError(f"message type must be a non-empty string, got {msg.type!r}")
    specs, blobs = [], []
    for name, arr in msg.arrays.items():
        a = np.asarray(arr)
        if a.dtype.byteorder == ">":
            a = a.astype(a.dtype.newbyteorder("<"))
        if not a.flags.c_contiguous:
            a = a.copy(order="C")   # (np.ascontiguousarray would make a 0-d array 1-d)
        if a.dtype.str not in DTYPES:
            raise WireError(f"array {name!r} has dtype {a.dtype} ({a.dtype.str}); the wire "
                            f"carries only {sorted(DTYPES)}")
        if a.ndim > MAX_ARRAY_DIMS:
            raise WireError(f"array {name!r} has {a.ndim} dimensions, at most "
                            f"{MAX_ARRAY_DIMS} go on the wire")
        specs.append([name, a.dtype.str, list(a.shape), a.nbytes])
        blobs.append(a.tobytes())
    try:
        header = json.dumps({"type": msg.type, "fields": msg.fields, "arrays": specs},
                            allow_nan=True, separators=(",", ":")).encode()
    except (TypeError, ValueError) as exc:
        raise WireError(f"fields of a {msg.type!r} message are not JSON values: {exc}") from None
    parts = [_PREAMBLE.pack(MAGIC, VERSION, 0, 0, len(header)), header,
             b"\0" * _pad(_PREAMBLE.size + len(header))]
    for blob in blobs:
        parts += [blob, b"\0" * _pad(len(blob))]
    return b"".join(parts)


def decode(data: bytes | bytearray | memoryview) -> Message:
    """The :class:`Message` in ``data``; :class:`WireError` if it is not one (wrong magic,
    another version, truncated, a dtype or shape that does not add up)."""
    buf = memoryview(bytes(data)) if not isinstance(data, bytes) else memoryview(data)
    if len(buf) < _PREAMBLE.size:
        raise WireError(f"{len(buf)} bytes: too short for a message ({_PREAMBLE.size} bytes "
                        f"of preamble)")
    magic, version, _flags, _res, hlen = _PREAMBLE.unpack_from(buf, 0)
    if magic != MAGIC:
        raise WireError(f"not an impep message (magic {bytes(magic)!r}, expected {MAGIC!r})")
    if version != VERSION:
        raise WireError(f"wire format version {version}, this impep speaks version {VERSION}: "
                        f"run the same impep version on the host and the client")
    if hlen > MAX_HEADER or _PREAMBLE.size + hlen > len(buf):
        raise WireError(f"header length {hlen} does not fit in {len(buf)} bytes")
    try:
        head = json.loads(bytes(buf[_PREAMBLE.size:_PREAMBLE.size + hlen]))
        mtype, fields_, specs = head["type"], head["fields"], head["arrays"]
    except (ValueError, KeyError, TypeError) as exc:
        raise WireError(f"bad JSON header: {exc}") from None
    if not isinstance(mtype, str) or not isinstance(fields_, dict) or \
            not isinstance(specs, list):
        raise WireError("header must hold a string type, a fields object and an arrays list")
    pos = _PREAMBLE.size + hlen
    pos += _pad(pos)
    arrays: dict[str, np.ndarray] = {}
    for spec in specs:
        try:
            name, dt, shape, nbytes = spec
            shape = tuple(int(s) for s in shape)
            nbytes = int(nbytes)
        except (ValueError, TypeError):
            raise WireError(f"bad array entry {spec!r}") from None
        if dt not in DTYPES:
            raise WireError(f"array {name!r}: dtype {dt!r} is not allowed on the wire")
        if len(shape) > MAX_ARRAY_DIMS or any(s < 0 for s in shape):
            raise WireError(f"array {name!r}: bad shape {shape}")
        dtype = np.dtype(dt)
        if math.prod(shape) * dtype.itemsize != nbytes:
            raise WireError(f"array {name!r}: shape {shape} of {dt} is not {nbytes} bytes")
        if pos + nbytes > len(buf):
            raise WireError(f"array {name!r} is truncated ({len(buf) - pos} of {nbytes} bytes)")
        arrays[str(name)] = np.frombuffer(buf, dtype, math.prod(shape), pos).reshape(
            shape).copy()
        pos += nbytes + _pad(nbytes)
    return Message(mtype, fields_, arrays)


def expect(msg: Message, mtype: str) -> Message:
    """``msg`` if it is of type ``mtype``, else :class:`WireError`."""
    if msg.type != mtype:
        raise WireError(f"expected a {mtype!r} message, got {msg.type!r}")
    return msg


# --------------------------------------------------------------------------------------------
# Samples <-> messages


def _opt_float(v: Any) -> float | None:
    return None if v is None else float(v)


def from_frame(f: StereoFrame) -> Message:
    return Message("stereo", {"t": float(f.t), "index": int(f.index)},
                   {"left": f.left, "right": f.right})


def to_frame(m: Message) -> StereoFrame:
    expect(m, "stereo")
    try:
        return StereoFrame(float(m.fields["t"]), m.arrays["left"], m.arrays["right"],
                           int(m.fields.get("index", 0)))
    except KeyError as exc:
        raise WireError(f"stereo message without {exc}") from None


def from_imu(s: ImuSample) -> Message:
    arrays = {"acc": np.asarray(s.acc, np.float64), "gyr": np.asarray(s.gyr, np.float64)}
    if s.mag is not None:
        arrays["mag"] = np.asarray(s.mag, np.float64)
    if s.quat is not None:
        arrays["quat"] = np.asarray(s.quat, np.float64)
    return Message("imu", {"t": float(s.t), "counter": s.counter,
                           "t_device": _opt_float(s.t_device)}, arrays)


def to_imu(m: Message) -> ImuSample:
    expect(m, "imu")
    try:
        counter = m.fields.get("counter")
        return ImuSample(float(m.fields["t"]), m.arrays["acc"], m.arrays["gyr"],
                         m.arrays.get("mag"), m.arrays.get("quat"),
                         None if counter is None else int(counter),
                         _opt_float(m.fields.get("t_device")))
    except KeyError as exc:
        raise WireError(f"imu message without {exc}") from None


def from_audio(b: AudioBlock) -> Message:
    return Message("audio", {"t": float(b.t), "samplerate": float(b.samplerate)},
                   {"data": np.asarray(b.data, np.float32)})


def to_audio(m: Message) -> AudioBlock:
    expect(m, "audio")
    try:
        data = m.arrays["data"]
        if data.ndim != 2 or data.shape[1] != 2 or data.dtype != np.float32:
            raise WireError(f"audio data must be (n, 2) float32, got {data.shape} {data.dtype}")
        return AudioBlock(float(m.fields["t"]), data, float(m.fields["samplerate"]))
    except KeyError as exc:
        raise WireError(f"audio message without {exc}") from None


def from_ptu_state(s: PanTiltState, watchdog_halts: int = 0) -> Message:
    return Message("ptu_state", {"t": float(s.t), "pan": float(s.pan), "tilt": float(s.tilt),
                                 "moving": bool(s.moving), "watchdog_halts": int(watchdog_halts)})


def to_ptu_state(m: Message) -> PanTiltState:
    expect(m, "ptu_state")
    try:
        return PanTiltState(float(m.fields["t"]), float(m.fields["pan"]),
                            float(m.fields["tilt"]), bool(m.fields.get("moving", False)))
    except KeyError as exc:
        raise WireError(f"ptu_state message without {exc}") from None

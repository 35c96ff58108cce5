"""A reader of OpenCV FileStorage YAML files (what ``cv2.FileStorage`` writes), in Python.

The stereo calibration is read here rather than by ``cv2.FileStorage``: OpenCV's own parser
can crash the process on a damaged file (memory corruption seen on random byte edits), and a
calibration file is user input. The subset read is what FileStorage writes at the top level:

::

    %YAML:1.0            (or %YAML 1.2 in newer OpenCV)
    ---
    name: 640                         a number
    name: "text" | text               a string
    name: !!opencv-matrix             a matrix: rows, cols, dt, data, indented below
       rows: 3
       cols: 3
       dt: d
       data: [ 1., 0., 0., 0., 1., 0.,
           0., 0., 1. ]

Other top-level values (nested maps, sequences) are skipped. Every error is a
:class:`ValueError` naming the line.
"""

from __future__ import annotations

import math
import re

import numpy as np

_KEY = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)\s*:\s*(.*)$")
_DTYPES = {"u": np.uint8, "c": np.int8, "w": np.uint16, "s": np.int16, "i": np.int32,
           "f": np.float32, "d": np.float64}
#: the values FileStorage itself writes for non-finite floats
_SPECIAL = {".nan": math.nan, ".inf": math.inf, "-.inf": -math.inf, "+.inf": math.inf}


def _number(text: str) -> float | int | None:
    t = text.strip()
    if t.lower() in _SPECIAL:
        return _SPECIAL[t.lower()]
    try:
        return int(t)
    except ValueError:
        pass
    try:
        return float(t)
    except ValueError:
        return None


def _scalar(text: str) -> float | int | str:
    t = text.strip()
    n = _number(t)
    if n is not None:
        return n
    if len(t) >= 2 and t[0] == t[-1] and t[0] in "\"'":
        return t[1:-1]
    return t


def _matrix(lines: list[tuple[int, str]], at: int) -> np.ndarray:
    """The !!opencv-matrix whose fields are ``lines`` (line number, text); ``at``: its key's
    line number."""
    fields: dict[str, str] = {}
    data: list[str] | None = None
    for no, text in lines:
        if data is not None and "]" not in "".join(data):
            data.append(text)
            continue
        m = _KEY.match(text.strip())
        if m is None:
            raise ValueError(f"line {no}: {text.strip()[:40]!r} in a matrix (expected rows, "
                             f"cols, dt, data)")
        key, value = m.groups()
        if key == "data":
            data = [value]
        else:
            fields[key] = value.strip()
    for key in ("rows", "cols", "dt"):
        if key not in fields:
            raise ValueError(f"line {at}: the matrix has no {key}")
    if data is None:
        raise ValueError(f"line {at}: the matrix has no data")
    rows, cols = _number(fields["rows"]), _number(fields["cols"])
    if not (isinstance(rows, int) and isinstance(cols, int) and rows >= 0 and cols >= 0):
        raise ValueError(f"line {at}: rows and cols must be whole numbers >= 0")
    dt = re.fullmatch(r"(\d*)([ucwsifd])", fields["dt"])
    if dt is None:
        raise ValueError(f"line {at}: dt {fields['dt']!r} is not an OpenCV element type")
    channels = int(dt.group(1) or 1)
    body = " ".join(data).strip()
    if not (body.startswith("[") and body.endswith("]")):
        raise ValueError(f"line {at}: the matrix's data is not a [ ... ] list")
    items = [s for s in body[1:-1].replace("\n", " ").split(",") if s.strip()]
    values = [_number(s) for s in items]
    if any(v is None for v in values):
        bad = next(s for s, v in zip(items, values) if v is None)
        raise ValueError(f"line {at}: {bad.strip()[:20]!r} in the matrix's data is not a number")
    if len(values) != rows * cols * channels:
        raise ValueError(f"line {at}: the matrix has {len(values)} values for rows {rows} × "
                         f"cols {cols} × {channels} channel(s)")
    a = np.array(values, np.float64)
    if channels > 1:
        return a.reshape(rows, cols, channels).astype(_DTYPES[dt.group(2)])
    return a.reshape(rows, cols).astype(_DTYPES[dt.group(2)])


def parse(text: str) -> dict[str, float | int | str | np.ndarray | None]:
    """The top-level entries of a FileStorage YAML document: numbers, strings and
    matrices (numpy arrays of their element type); other values as None."""
    lines = text.splitlines()
    k = 0
    while k < len(lines) and not lines[k].strip():
        k += 1
    if k == len(lines) or not re.match(r"%YAML[: ]\d+\.\d+\s*$", lines[k].strip()):
        raise ValueError("line 1: not an OpenCV YAML file (it starts with %YAML:1.0 or "
                         "%YAML 1.x)")
    k += 1
    if k < len(lines) and lines[k].strip() == "---":
        k += 1
    out: dict[str, float | int | str | np.ndarray | None] = {}
    while k < len(lines):
        text = lines[k]
        if not text.strip() or text.lstrip().startswith("#"):
            k += 1
            continue
        if text[0].isspace():
            raise ValueError(f"line {k + 1}: indented where a top-level name was expected")
        m = _KEY.match(text)
        if m is None:
            raise ValueError(f"line {k + 1}: {text.strip()[:40]!r} is not 'name: value'")
        key, value = m.groups()
        at = k + 1
        k += 1
        block: list[tuple[int, str]] = []      # the value's indented lines
        while k < len(lines) and (not lines[k].strip() or lines[k][0].isspace()):
            if lines[k].strip():
                block.append((k + 1, lines[k]))
            k += 1
        value = value.strip()
        if value.startswith("!!opencv-matrix"):
            out[key] = _matrix(block, at)
        elif value and not block and value[0] not in "[{":
            out[key] = _scalar(value)
        else:
            out[key] = None                    # a nested map or a sequence: not read
    return out


def read(path) -> dict[str, float | int | str | np.ndarray | None]:
    """:func:`parse` of the file at ``path`` (UTF-8; ValueError if it is not text)."""
    with open(path, "rb") as fh:
        raw = fh.read()
    if b"\0" in raw:
        raise ValueError("it holds NUL bytes: not a text file")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"byte {exc.start} is not UTF-8 text") from None
    return parse(text)

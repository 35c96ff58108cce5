"""Directed Perception PTU ASCII protocol: a pure codec (text in, messages out; no I/O).

Facts from the Directed Perception PTU-D46 user's manual (v2.14; newer units' CR LF after the
PTU-D300 manual and the E-series command reference): a command is ``<cmd><param><delim>`` with
a space as delimiter; the unit answers ``*`` (done), ``* <result>`` (a query's answer) or
``! <message>`` (refused). With echo on
(the power-up default) the unit first repeats the command on the same line (``PP * 22``).
Limit hits arrive unprompted as ``!P`` / ``!T``. The D46 ends lines with CR, newer units with
CR LF: :class:`LineSplitter` splits on either and drops empty lines.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

#: every command the driver may send, with whether it takes a signed integer parameter
COMMANDS: dict[str, bool] = {
    "PP": True, "TP": True, "PO": True, "TO": True, "PS": True, "TS": True, "PA": True,
    "TA": True, "PB": True, "TB": True, "PU": True, "TU": True, "PL": True, "TL": True,
    "PR": False, "TR": False, "PN": False, "PX": False, "TN": False, "TX": False, "PD": False,
    "TD": False, "I": False, "S": False, "A": False, "H": False, "HP": False, "HT": False,
    "R": False, "L": False, "LE": False, "LD": False, "CI": False, "CV": False, "V": False,
    "DS": False, "DR": False, "DF": False, "EE": False, "ED": False, "FV": False, "FT": False,
}

_NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?")
_LIMIT_HIT = re.compile(r"^(?:!\s*[PT])+")


class CodecError(ValueError):
    """A command that cannot be encoded, or a reply that says nothing usable."""


def encode(cmd: str, value: int | None = None) -> bytes:
    """Bytes for one command: ``encode("PP", -500) == b"PP-500 "``; ``encode("PP") == b"PP "``
    (a query). Refuses unknown commands and non-integer parameters before anything is sent."""
    c = cmd.upper()
    if c not in COMMANDS:
        raise CodecError(f"unknown PTU command {cmd!r}")
    if value is None:
        return f"{c} ".encode("ascii")
    if not COMMANDS[c]:
        raise CodecError(f"PTU command {c} takes no parameter, got {value!r}")
    if isinstance(value, bool) or not isinstance(value, int):
        raise CodecError(f"PTU parameters are integers (positions, positions/s), got {value!r}")
    return f"{c}{value:d} ".encode("ascii")


class LineSplitter:
    """Feed bytes as they arrive; get complete lines back (CR, LF or CR LF terminated)."""

    def __init__(self, max_line: int = 4096) -> None:
        self._buf = bytearray()
        self.max_line = max_line
        self.discarded = 0  # bytes thrown away (non-ASCII garbage, overlong lines)

    def feed(self, data: bytes) -> list[str]:
        self._buf.extend(data)
        lines: list[str] = []
        while True:
            i = next((k for k, b in enumerate(self._buf) if b in (10, 13)), -1)
            if i < 0:
                if len(self._buf) > self.max_line:
                    self.discarded += len(self._buf)
                    self._buf.clear()
                return lines
            raw = bytes(self._buf[:i])
            del self._buf[:i + 1]
            text = _clean(raw)
            self.discarded += len(raw) - len(text)
            text = text.strip()
            if text:
                lines.append(text)

    def pending(self) -> str:
        """The partial line held so far (the unit is still typing it)."""
        return _clean(bytes(self._buf))

    def clear(self) -> None:
        self.discarded += len(self._buf)
        self._buf.clear()


def _clean(raw: bytes) -> str:
    # the unit speaks printable ASCII only: anything else on the wire is line noise
    return "".join(chr(b) for b in raw if 32 <= b < 127)


@dataclass(frozen=True)
class Reply:
    """One parsed reply line.

    ok: ``*`` (True) or ``!`` (False); text: what follows the mark (a query's result or the
    unit's refusal message); limit_hits: ``"P"``/``"T"`` for each unsolicited limit hit that
    preceded the mark on this line; echo: the command text the unit echoed, if any.
    """

    ok: bool
    text: str
    limit_hits: tuple[str, ...] = ()
    echo: str = ""

    def number(self) -> float:
        """The first number in the result (``* 185.1428 seconds arc per Pan position``)."""
        m = _NUMBER.search(self.text)
        if m is None:
            raise CodecError(f"reply {self.text!r} holds no number")
        return float(m.group())

    def integer(self) -> int:
        v = self.number()
        if v != int(v):
            raise CodecError(f"reply {self.text!r} holds no integer")
        return int(v)


def parse_line(line: str, sent: str | None = None) -> Reply | tuple[str, ...] | None:
    """Parse one line from the unit.

    ``sent`` is the command text just sent (``"PP-500"``), used to strip its echo. Returns a
    :class:`Reply`, a tuple of limit hits when the line holds nothing else (``"!P"``), or None
    for a line that is neither (start-up banner text, noise).
    """
    s = line.strip()
    echo = ""
    if sent:
        head = sent.strip().upper()
        if s.upper().startswith(head):
            echo, s = s[:len(head)], s[len(head):].lstrip()
    hits: list[str] = []
    m = _LIMIT_HIT.match(s)
    if m and (m.end() == len(s) or s[m.end()] in "*!"):
        hits = [c.upper() for c in m.group() if c.upper() in "PT"]
        s = s[m.end():].lstrip()
        if not s:
            return tuple(hits)
    if s[:1] not in ("*", "!"):
        # text before the mark: the echo of a command we did not name, or line noise
        marks = [i for i in (s.find("*"), s.find("!")) if i >= 0]
        if not marks:
            return None
        cut = min(marks)
        s = s[cut:]
    if s.startswith("*"):
        return Reply(True, s[1:].strip(), tuple(hits), echo)
    return Reply(False, s[1:].strip(), tuple(hits), echo)


def is_query(cmd: str, value: int | None) -> bool:
    """Whether the command's answer carries a result (``* <result>``)."""
    c = cmd.upper()
    return value is None and (COMMANDS.get(c, False) or c in {
        "PR", "TR", "PN", "PX", "TN", "TX", "PD", "TD", "L", "V"})

"""The PTU codec on the exact exchanges of the PTU-D46 user's manual (v2.14)."""

import pytest
from hypothesis import given
from hypothesis import strategies as st

from impep.drivers.ptu_codec import CodecError, LineSplitter, Reply, encode, is_query, parse_line


def test_encode_commands_and_queries():
    assert encode("PP", -500) == b"PP-500 "
    assert encode("pp", 1500) == b"PP1500 "
    assert encode("PP") == b"PP "
    assert encode("A") == b"A "
    with pytest.raises(CodecError, match="unknown"):
        encode("ZZ")
    with pytest.raises(CodecError, match="takes no parameter"):
        encode("A", 3)
    with pytest.raises(CodecError, match="integers"):
        encode("PP", 1.5)  # type: ignore[arg-type]


@pytest.mark.parametrize("line, sent, ok, text", [
    ("PP-500 *", "PP-500", True, ""),                                   # echo on
    ("A *", "A", True, ""),
    ("PO * Current Pan position is -500", "PO", True, "Current Pan position is -500"),
    ("PR * 185.1428 seconds arc per Pan position", "PR", True,
     "185.1428 seconds arc per Pan position"),
    ("PN * Minimum Pan position is -3090", "PN", True, "Minimum Pan position is -3090"),
    ("PP3200 ! Maximum allowable Pan position is 3090", "PP3200", False,
     "Maximum allowable Pan position is 3090"),
    ("PU * Maximum Pan speed is 2902 positions/sec", "PU", True,
     "Maximum Pan speed is 2902 positions/sec"),
    ("PS3300 ! Pan speed cannot exceed 2902 positions/sec", "PS3300", False,
     "Pan speed cannot exceed 2902 positions/sec"),
    ("PL20 ! Motor speed cannot be less than 31 pos/sec", "PL20", False,
     "Motor speed cannot be less than 31 pos/sec"),
    ("! Illegal Command Entered", "XX", False, "Illegal Command Entered"),
    ("PP * 22", "PP", True, "22"),
    ("* 22", "PP", True, "22"),                                          # echo off, terse
    ("*", "PP-500", True, ""),
])
def test_parse_the_notes_exchanges(line, sent, ok, text):
    r = parse_line(line, sent)
    assert isinstance(r, Reply)
    assert (r.ok, r.text) == (ok, text)


def test_numbers_from_verbose_and_terse_answers():
    assert parse_line("PR * 185.1428 seconds arc per Pan position", "PR").number() == 185.1428
    assert parse_line("PO * Current Pan position is -500", "PO").integer() == -500
    assert parse_line("* -907", "TN").integer() == -907
    with pytest.raises(CodecError):
        parse_line("*", "PP").number()


def test_limit_hits():
    assert parse_line("!P") == ("P",)
    assert parse_line("!T") == ("T",)
    r = parse_line("!T!T!P!P*", "R")
    assert isinstance(r, Reply) and r.ok and r.limit_hits == ("T", "T", "P", "P")
    # a refusal is not a limit hit
    r = parse_line("! Pan speed cannot exceed 2902 positions/sec")
    assert isinstance(r, Reply) and not r.ok and r.limit_hits == ()


def test_banner_lines_are_not_replies():
    assert parse_line("Pan-Tilt Controller v2.14.0, (C)1991-2007 Directed Perception") is None
    assert parse_line("Initializing...") is None


def test_line_splitter_cr_crlf_and_pieces():
    s = LineSplitter()
    assert s.feed(b"* 1\r* 2\r\n") == ["* 1", "* 2"]      # D46: CR; newer: CR LF
    assert s.feed(b"* 3") == []
    assert s.pending() == "* 3"
    assert s.feed(b"4\r\n\r\n") == ["* 34"]               # empty lines dropped
    assert s.feed(b"\x00\xff* 5\n") == ["* 5"]             # non-ASCII noise stripped
    assert s.discarded == 2


def test_queries_know_their_answers_carry_a_result():
    assert is_query("PP", None) and is_query("PR", None) and is_query("V", None)
    assert not is_query("PP", 5) and not is_query("A", None) and not is_query("H", None)


@given(st.binary(max_size=300))
def test_random_bytes_never_break_the_splitter_or_parser(data):
    s = LineSplitter()
    for line in s.feed(data):
        parse_line(line, "PP")   # returns something or None, never raises

"""The FileStorage YAML reader against what OpenCV writes, its errors, and damaged files."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from impep.vision.opencv_yaml import parse, read


def _written(path):
    import cv2
    rng = np.random.default_rng(4)
    mats = {"K1": rng.normal(size=(3, 3)) * 1e3, "P2": rng.normal(size=(3, 4)),
            "D1": rng.normal(size=(1, 5)), "view_index": np.arange(30.0).reshape(-1, 1),
            "ints": np.arange(6, dtype=np.int32).reshape(2, 3),
            "odd": np.array([[math.nan, math.inf, -math.inf, 1e-300]])}
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for k, m in mats.items():
        fs.write(k, m)
    fs.write("image_width", 640)
    fs.write("sigma_min_m", 0.0123)
    fs.write("calibration_time", "2026-12-21T16:00:00Z")
    fs.release()
    return mats


def test_reads_what_filestorage_writes_exactly(tmp_path):
    p = tmp_path / "s.yaml"
    mats = _written(p)
    doc = read(p)
    for k, m in mats.items():      # written with 17 significant digits: read back exactly
        np.testing.assert_array_equal(doc[k], m)
        assert doc[k].dtype == m.dtype
    assert doc["image_width"] == 640 and isinstance(doc["image_width"], int)
    assert doc["sigma_min_m"] == 0.0123
    assert doc["calibration_time"] == "2026-12-21T16:00:00Z"


def test_older_opencv_header_and_nested_values_skipped():
    doc = parse('%YAML:1.0\n---\nw: 3\nnested:\n   a: 1\nlist: [ 1, 2 ]\nname: "x y"\n')
    assert doc == {"w": 3, "nested": None, "list": None, "name": "x y"}


@pytest.mark.parametrize("text, words", [
    ("w: 3\n", "line 1: not an OpenCV YAML file"),
    ("%YAML 1.2\n---\n  w: 3\n", "line 3: indented"),
    ("%YAML 1.2\n---\nK: !!opencv-matrix\n   rows: 2\n   cols: 2\n   dt: d\n"
     "   data: [ 1., 2., 3. ]\n", "line 3: the matrix has 3 values for rows 2 × cols 2"),
    ("%YAML 1.2\n---\nK: !!opencv-matrix\n   cols: 2\n   dt: d\n   data: [ 1., 2. ]\n",
     "line 3: the matrix has no rows"),
    ("%YAML 1.2\n---\nK: !!opencv-matrix\n   rows: 1\n   cols: 2\n   dt: d\n"
     "   data: [ 1., two ]\n", "'two' in the matrix's data is not a number"),
    ("%YAML 1.2\n---\nK: !!opencv-matrix\n   rows: 1\n   cols: 1\n   dt: q\n"
     "   data: [ 1. ]\n", "dt 'q' is not an OpenCV element type"),
    ("%YAML 1.2\n---\nnot a key\n", "line 3: 'not a key' is not 'name: value'"),
])
def test_errors_name_the_line(text, words):
    with pytest.raises(ValueError, match=words):
        parse(text)


def test_binary_and_non_utf8_files_are_refused(tmp_path):
    p = tmp_path / "b.yaml"
    p.write_bytes(b"%YAML 1.2\n\0\0")
    with pytest.raises(ValueError, match="NUL bytes"):
        read(p)
    p.write_bytes(b"%YAML 1.2\n---\nw: \xff\n")
    with pytest.raises(ValueError, match="byte 17 is not UTF-8"):
        read(p)


@settings(max_examples=300, deadline=None)
@given(cut=st.integers(0, 400), junk=st.binary(min_size=1, max_size=12))
def test_a_damaged_file_is_a_value_error_or_parses(tmp_path_factory, cut, junk):
    """Any byte edit of a real file: parsed, or one ValueError (OpenCV's own parser could
    take the process down on such input; this one is plain Python)."""
    d = tmp_path_factory.getbasetemp() / "yaml_fuzz"
    d.mkdir(exist_ok=True)
    good = d / "good.yaml"
    if not good.exists():
        _written(good)
    data = good.read_bytes()
    p = d / "bad.yaml"
    p.write_bytes(data[:cut] + junk + data[cut + len(junk):])
    try:
        read(p)
    except ValueError:
        pass

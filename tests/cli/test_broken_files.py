"""Every file the project reads, broken in the ways a user breaks them: exit 2, one line on
stderr naming the file (and the key or option), no traceback, before any device opens or any
kernel is built. Plus a fuzz of the loaders: a broken file is always the loader's own error."""

from __future__ import annotations

import errno
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from impep.cli import calibrate, run
from impep.cli.common import EXIT_USAGE

_NOT_BUILT = "kernels must not be built for a broken input"


@pytest.fixture(autouse=True)
def _no_kernel_build(monkeypatch):
    """A broken input is refused before the kernels are built or a device opens."""
    import impep.bvm.live.rig as rig_mod
    import impep.kernels_build as kb

    def refuse(*a, **k):
        raise AssertionError(_NOT_BUILT)
    monkeypatch.setattr(kb, "ensure_built", refuse)
    monkeypatch.setattr(rig_mod, "open_rig", refuse)


def write_stereo_yaml(path: Path) -> Path:
    """A valid stereo calibration (what impep-calibrate stereo writes), without a sweep."""
    import cv2
    f, b = 700.0, 0.3
    K = np.array([[f, 0, 320], [0, f, 240], [0, 0, 1.0]])
    P1 = np.hstack([K, np.zeros((3, 1))])
    P2 = P1.copy()
    P2[0, 3] = -f * b
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for name, m in (("K1", K), ("D1", np.zeros((1, 5))), ("R1", np.eye(3)), ("P1", P1),
                    ("K2", K), ("D2", np.zeros((1, 5))), ("R2", np.eye(3)), ("P2", P2)):
        fs.write(name, m)
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.release()
    return path


def fake_table_bytes() -> bytes:
    from impep.bvm.live.rig import fake_cue_table_path
    return fake_cue_table_path().read_bytes()


def rig_with(tmp: Path, **calibration: str) -> Path:
    lines = []
    if "stereo" in calibration:
        lines += ["[cameras]", f'calibration = "{calibration["stereo"]}"']
    if "table" in calibration:
        lines += ["[audio]", f'calibration = "{calibration["table"]}"']
    p = tmp / "rig.toml"
    p.write_text("\n".join(lines) + "\n")
    return p


def _garbage_npz(tmp: Path) -> Path:
    p = tmp / "table.npz"
    p.write_bytes(fake_table_bytes()[:3000])          # truncated mid-file
    return p


def _text_table(tmp: Path) -> Path:
    p = tmp / "table.npz"
    p.write_text("azimuth, itd\n0, 0.0\n")
    return p


def _zip_not_table(tmp: Path) -> Path:
    p = tmp / "table.npz"
    with zipfile.ZipFile(p, "w") as z:
        z.writestr("readme.txt", "hello")
    return p


def _stereo(tmp: Path, content: bytes | None) -> Path:
    p = tmp / "stereo.yaml"
    if content is not None:
        p.write_bytes(content)
    return p


def _stereo_truncated(tmp: Path) -> Path:
    p = write_stereo_yaml(tmp / "stereo.yaml")
    p.write_bytes(p.read_bytes()[:300])
    return p


def _stereo_bad_shape(tmp: Path) -> Path:
    p = write_stereo_yaml(tmp / "stereo.yaml")
    text = p.read_text().replace("rows: 3\n   cols: 4", "rows: 2\n   cols: 6", 1)
    p.write_text(text)
    return p


def _scenario(tmp: Path, text: str | bytes) -> Path:
    p = tmp / "scene.toml"
    p.write_bytes(text if isinstance(text, bytes) else text.encode())
    return p


def _sofa_head(tmp: Path, convention: str | None = "SimpleFreeFieldHRIR",
               samplerate: float = 44100.0) -> Path:
    """A scenario whose head = "head.sofa": a small file of ``convention`` (None: a text
    file named .sofa) at ``samplerate``."""
    f = tmp / "head.sofa"
    if convention is None:
        f.write_text("azimuth, left, right\n0, 1, 1\n")
    else:
        import sofar
        s = sofar.Sofa(convention)
        s.Data_IR = np.zeros((1, 2, 16))
        s.Data_Delay = np.zeros((1, 2))
        s.Data_SamplingRate = samplerate
        sofar.write_sofa(str(f), s)
    return _scenario(tmp, '[scenario]\nhead = "head.sofa"\n')


def _binaural_head(tmp: Path) -> Path:
    """A rig file for the sweep whose scenario's head is a GeneralFIR file: that file."""
    _rig_file(tmp, f'[devices]\nscenario = "{_sofa_head(tmp, "GeneralFIR")}"\n'.encode())
    return tmp / "head.sofa"


def _rig_file(tmp: Path, content: bytes) -> Path:
    p = tmp / "rig.toml"
    p.write_bytes(content)
    return p


def _journal(tmp: Path, content: bytes) -> Path:
    out = tmp / "sweep"
    out.mkdir()
    (out / "journal.sqlite").write_bytes(content)
    return out


def _sqlite_not_journal(tmp: Path) -> Path:
    import sqlite3
    out = tmp / "sweep"
    out.mkdir()
    db = sqlite3.connect(out / "journal.sqlite")
    db.execute("CREATE TABLE t(x)")
    db.commit()
    db.close()
    return out


#: (id, builder(tmp) -> path, argv(path) -> (tool, argv), words the line must hold)
CASES = [
    # rig files
    ("rig-missing", lambda t: t / "nope.toml",
     lambda p: (run, ["--config", str(p), "--check"]), ["no such rig file"]),
    ("rig-binary", lambda t: _rig_file(t, bytes(range(256)) * 4),
     lambda p: (run, ["--config", str(p), "--check"]), ["not a rig file"]),
    ("rig-not-toml", lambda t: _rig_file(t, b"[bvm\nn = 3\n"),
     lambda p: (run, ["--fake", "--config", str(p)]), ["not valid TOML"]),
    ("rig-wrong-type", lambda t: _rig_file(t, b'[bvm]\nn = "ten"\n'),
     lambda p: (run, ["--fake", "--config", str(p)]), ["bvm.n", "must be"]),
    ("rig-unknown-key", lambda t: _rig_file(t, b"[bvm]\nrho_maxx_m = 3.0\n"),
     lambda p: (run, ["--fake", "--config", str(p)]), ["unknown key bvm.rho_maxx_m"]),
    ("rig-directory", lambda t: t,
     lambda p: (run, ["--config", str(p), "--check"]), ["is a directory"]),
    # scenarios
    ("scenario-unknown", lambda t: Path("no_such_scene"),
     lambda p: (run, ["--fake", "--scenario", str(p)]), ["unknown scenario", "two_speakers"]),
    ("scenario-missing-file", lambda t: t / "gone.toml",
     lambda p: (run, ["--fake", "--scenario", str(p)]), ["no such scenario file"]),
    ("scenario-key-type", lambda t: _scenario(t, '[scenario]\nduration = "long"\n'),
     lambda p: (run, ["--fake", "--scenario", str(p)]), ["scenario.duration", "number"]),
    ("scenario-object-type", lambda t: _scenario(
        t, '[[object]]\nshape = "box"\nposition = [0, 0, 2]\nalbedo = "grey"\n'),
     lambda p: (run, ["--fake", "--scenario", str(p)]), ["object[0].albedo", "number"]),
    ("scenario-active-type", lambda t: _scenario(
        t, '[[source]]\nposition = [0, 0, 2]\nactive = [1, 2]\n'),
     lambda p: (run, ["--fake", "--scenario", str(p)]), ["source[0].active", "pairs"]),
    ("scenario-unknown-key", lambda t: _scenario(t, '[scenario]\nduraton = 3\n'),
     lambda p: (run, ["--fake", "--scenario", str(p)]), ["unknown key 'duraton'"]),
    ("scenario-binary", lambda t: _scenario(t, b"\xff\xfe\x00\x01" * 64),
     lambda p: (run, ["--fake", "--scenario", str(p)]), ["not a scenario"]),
    ("scenario-not-toml", lambda t: _scenario(t, "[[object]\n"),
     lambda p: (run, ["--fake", "--scenario", str(p)]), ["not valid TOML"]),
    ("scenario-head-missing", lambda t: _scenario(t, '[scenario]\nhead = "gone.sofa"\n'),
     lambda p: (run, ["--fake", "--scenario", str(p)]),
     ["scenario.head", "gone.sofa", "no such file", "SimpleFreeFieldHRIR"]),
    ("scenario-head-not-sofa", lambda t: _sofa_head(t, None),
     lambda p: (run, ["--fake", "--scenario", str(p)]),
     ["scenario.head", "head.sofa", "not a readable SOFA file", "SimpleFreeFieldHRIR"]),
    ("scenario-head-other-convention", lambda t: _sofa_head(t, "GeneralFIR"),
     lambda p: (run, ["--fake", "--scenario", str(p)]),
     ["head.sofa", "GeneralFIR convention", "allowed", "SimpleFreeFieldHRIR"]),
    ("scenario-head-samplerate", lambda t: _sofa_head(t, samplerate=48000.0),
     lambda p: (run, ["--fake", "--scenario", str(p)]),
     ["head.sofa", "48000 Hz", "44100 Hz", "audio.samplerate"]),
    ("binaural-head-other-convention", _binaural_head,
     lambda p: (calibrate, ["binaural", "--config", str(p.parent / "rig.toml"), "--out",
                            str(p.parent / "o")]),
     ["head.sofa", "GeneralFIR convention", "SimpleFreeFieldHRIR"]),
    # stereo calibration (cameras.calibration)
    ("stereo-missing", lambda t: _stereo(t, None),
     lambda p: (run, ["--fake", "--config", str(rig_with(p.parent, stereo=p))]),
     ["cameras.calibration", "no stereo calibration"]),
    ("stereo-garbage", lambda t: _stereo(t, b"\x89PNG\r\n\x1a\n" + bytes(200)),
     lambda p: (run, ["--fake", "--config", str(rig_with(p.parent, stereo=p))]),
     ["cameras.calibration", "not a stereo calibration"]),
    ("stereo-text", lambda t: _stereo(t, b"focal: 700\nbaseline: 0.3\n"),
     lambda p: (run, ["--fake", "--config", str(rig_with(p.parent, stereo=p))]),
     ["not a stereo calibration"]),
    ("stereo-bad-yaml", lambda t: _stereo(t, b"%YAML:1.0\n---\nP1: !!opencv-matrix\n  rows: [\n"),
     lambda p: (run, ["--fake", "--config", str(rig_with(p.parent, stereo=p))]),
     ["cameras.calibration"]),
    ("stereo-truncated", _stereo_truncated,
     lambda p: (run, ["--fake", "--config", str(rig_with(p.parent, stereo=p))]),
     ["cameras.calibration"]),
    ("stereo-bad-shape", _stereo_bad_shape,
     lambda p: (run, ["--fake", "--config", str(rig_with(p.parent, stereo=p))]),
     ["P1", "3x4"]),
    ("stereo-check", lambda t: _stereo(t, b"\0\0\0"),
     lambda p: (run, ["--check", "--fake", "--config", str(rig_with(p.parent, stereo=p))]),
     ["cameras.calibration"]),
    # binaural tables (audio.calibration)
    ("table-missing", lambda t: t / "gone.npz",
     lambda p: (run, ["--fake", "--config", str(rig_with(p.parent, table=p))]),
     ["audio.calibration", "no such binaural table"]),
    ("table-truncated", _garbage_npz,
     lambda p: (run, ["--fake", "--config", str(rig_with(p.parent, table=p))]),
     ["audio.calibration", "truncated"]),
    ("table-text", _text_table,
     lambda p: (run, ["--fake", "--config", str(rig_with(p.parent, table=p))]),
     ["audio.calibration", "not a readable binaural table", "not an .npz"]),
    ("table-other-zip", _zip_not_table,
     lambda p: (run, ["--fake", "--config", str(rig_with(p.parent, table=p))]),
     ["audio.calibration"]),
    ("table-check", _text_table,
     lambda p: (run, ["--check", "--fake", "--config", str(rig_with(p.parent, table=p))]),
     ["audio.calibration"]),
    # the binaural sweep's journal
    ("journal-text", lambda t: _journal(t, b"measurements\n1, 2, 3\n" * 10),
     lambda p: (calibrate, ["binaural", "--fake", "--out", str(p), "--resume"]),
     ["journal.sqlite", "not an SQLite journal"]),
    ("journal-truncated", lambda t: _journal(t, b"SQLite format 3\x00" + bytes(80)),
     lambda p: (calibrate, ["binaural", "--fake", "--out", str(p), "--resume"]),
     ["journal.sqlite"]),
    ("journal-other-db", _sqlite_not_journal,
     lambda p: (calibrate, ["binaural", "--fake", "--out", str(p), "--resume"]),
     ["journal.sqlite", "not a binaural journal"]),
    ("journal-none", lambda t: t,
     lambda p: (calibrate, ["binaural", "--fake", "--out", str(p), "--resume"]),
     ["no journal", "--resume"]),
    # outputs
    ("out-is-a-file", lambda t: _rig_file(t, b""),
     lambda p: (run, ["--fake", "--out", str(p)]), ["--out", "not a directory"]),
    ("record-is-a-dir", lambda t: t,
     lambda p: (run, ["--fake", "--record", str(p)]), ["--record", "is a directory"]),
    ("binaural-out-is-a-file", lambda t: _rig_file(t, b""),
     lambda p: (calibrate, ["binaural", "--fake", "--out", str(p)]), ["--out"]),
    ("stereo-out-is-a-file", lambda t: _rig_file(t, b""),
     lambda p: (calibrate, ["stereo", "--fake", "--out", str(p)]), ["--out"]),
    ("sofa-is-a-dir", lambda t: t,
     lambda p: (calibrate, ["binaural", "--fake", "--out", str(p / "o"), "--stimulus", "sweep",
                            "--sofa", str(p)]), ["--sofa", "is a directory"]),
    # options
    ("sofa-needs-the-sweep", lambda t: t / "head.sofa",
     lambda p: (calibrate, ["binaural", "--fake", "--out", str(p.parent / "o"), "--sofa",
                            str(p)]), ["--sofa", "--stimulus sweep"]),
    ("resume-seed", lambda t: t,
     lambda p: (calibrate, ["binaural", "--fake", "--out", str(p), "--resume", "--seed", "5"]),
     ["--seed", "resumed"]),
]


def one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and "unexpected" not in err, err
    lines = err.splitlines()
    assert len(lines) == 1, err
    return lines[0]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_broken_input_exits_2_with_one_line_naming_it(case, tmp_path, capsys):
    name, make, argv, words = case
    path = make(tmp_path)
    tool, args = argv(path)
    rc = tool.main(args)
    line = one_line(capsys)
    assert rc == EXIT_USAGE, line
    if not name.startswith("resume-"):         # an option's mistake names the option
        assert str(path) in line or path.name in line, line
    for w in words:
        assert w in line, (w, line)


# ---------------------------------------------------------------------------- outputs


def _tmpfs(path: Path, opts: str):
    import subprocess
    path.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(path)],
                       capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.decode().strip()[:80]})")
    return path


def _umount(path: Path) -> None:
    import subprocess
    subprocess.run(["umount", str(path)], capture_output=True)


@pytest.mark.parametrize("opts,words", [("size=200k", ["no space left on", "--out"]),
                                        ("size=20m,ro", ["Read-only file system", "--out"])])
def test_out_on_a_full_or_read_only_disk_is_refused_before_anything_starts(
        tmp_path, capsys, opts, words):
    mnt = _tmpfs(tmp_path / "mnt", opts)
    try:
        for tool, args in ((run, ["--fake", "--out", str(mnt / "out")]),
                           (calibrate, ["binaural", "--fake", "--out", str(mnt / "out")]),
                           (calibrate, ["-v", "stereo", "--fake", "--out", str(mnt)])):
            rc = tool.main(args)
            err = capsys.readouterr().err
            line = [l for l in err.splitlines() if l.startswith("impep-")][-1]
            assert rc == EXIT_USAGE, err
            assert all(w in line for w in words), line
    finally:
        _umount(mnt)


def test_out_not_writable_is_refused(tmp_path, capsys, monkeypatch):
    """A read-only directory (monkeypatched: root writes anywhere)."""
    import builtins
    real_open = builtins.open

    def ro_open(file, mode="r", *a, **k):
        if ".impep-write-test" in str(file) and "w" in mode:
            raise PermissionError(errno.EACCES, "Permission denied", str(file))
        return real_open(file, mode, *a, **k)
    monkeypatch.setattr(builtins, "open", ro_open)
    assert run.main(["--fake", "--out", str(tmp_path)]) == EXIT_USAGE
    line = one_line(capsys)
    assert str(tmp_path) in line and "cannot write there" in line


# ---------------------------------------------------------------------------- loaders


def test_a_broken_snapshot_names_the_file(tmp_path):
    from impep.bvm.grid import Grid
    from impep.bvm.snapshot import SnapshotError, load_snapshot, save_snapshot

    g = Grid(2, 1.0, 2.0, np.radians(45), np.radians(45))
    good = save_snapshot(tmp_path / "map.npz", np.zeros(g.shape, np.float32), g, 1.0, 0, 0)
    head, occ = load_snapshot(good)
    assert head["t"] == 1.0 and occ.shape == g.shape
    data = good.read_bytes()
    for name, content in (("truncated.npz", data[: len(data) // 2]), ("text.npz", b"hi\n"),
                          ("empty.npz", b"")):
        p = tmp_path / name
        p.write_bytes(content)
        with pytest.raises(SnapshotError, match=name):
            load_snapshot(p)
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(SnapshotError, match="other.npz"):
        load_snapshot(tmp_path / "other.npz")
    with pytest.raises(SnapshotError, match="no such snapshot"):
        load_snapshot(tmp_path / "gone.npz")


_FUZZ = settings(max_examples=60, deadline=None,
                 suppress_health_check=[HealthCheck.function_scoped_fixture])


@_FUZZ
@given(st.binary(max_size=400))
def test_fuzz_rig_file_bytes(tmp_path, data):
    from impep.config import ConfigError, load_rig
    p = tmp_path / "fuzz.toml"
    p.write_bytes(data)
    try:
        load_rig(p)
    except ConfigError as exc:
        assert str(p) in str(exc)


def _mutations(text: str):
    return st.tuples(st.integers(0, len(text)), st.integers(0, 12),
                     st.text(alphabet='[]="0123456789.,-abcxyz\n ', max_size=8))


_SCENE = (Path(__file__).resolve().parents[2] / "fakes" / "scenarios" /
          "two_speakers.toml").read_text()


@_FUZZ
@given(_mutations(_SCENE))
def test_fuzz_scenario_edits(tmp_path, edit):
    from impep.fakes.sim.world import ScenarioError, load_scenario
    i, cut, insert = edit
    p = tmp_path / "fuzz.toml"
    p.write_text(_SCENE[:i] + insert + _SCENE[i + cut:])
    try:
        load_scenario(str(p))
    except ScenarioError as exc:
        assert str(p) in str(exc)


@_FUZZ
@given(st.integers(0, 8000), st.binary(max_size=16))
def test_fuzz_binaural_table_bytes(tmp_path, cut, junk):
    from impep.calibration.binaural_table import BinauralTable, BinauralTableError
    data = fake_table_bytes()
    p = tmp_path / "t.npz"
    p.write_bytes(data[:cut] + junk)
    try:
        BinauralTable.load(p)
    except BinauralTableError as exc:
        assert str(p) in str(exc)


@_FUZZ
@given(st.integers(0, 2000), st.binary(max_size=24))
def test_fuzz_stereo_yaml_bytes(tmp_path, cut, junk):
    from impep.vision.stereo import CalibrationFileError, StereoRig
    p = tmp_path / "stereo.yaml"
    if not (tmp_path / "good.yaml").exists():
        write_stereo_yaml(tmp_path / "good.yaml")
    data = (tmp_path / "good.yaml").read_bytes()
    p.write_bytes(data[:cut] + junk + data[cut + len(junk):])
    try:
        StereoRig.load(p)
    except CalibrationFileError as exc:
        assert str(p) in str(exc)

"""Nothing lost: results written as a run goes (atomically), a full disk said as such by every
tool and what was written before it kept; the sweep's journal on a really full disk."""

from __future__ import annotations

import errno
import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from impep.bvm.live import Runtime, open_rig
from impep.config import parse_rig

SMALL = """
[cameras]
width = 320
height = 240
focal_px = 350.0
"""


def _runtime(out: Path, **kw):
    r = parse_rig(SMALL, "t.toml")
    opened = open_rig(r, fake=True, scenario="lab", rate=math.inf)
    rt = Runtime(r, ptu=opened.ptu, stereo=opened.stereo, audio=opened.audio, imu=opened.imu,
                 stereo_rig=opened.stereo_rig, cue_table=opened.cue_table, out=out,
                 scenario="lab", **kw)
    return rt, opened


def test_summary_and_snapshots_are_on_disk_while_the_run_goes(tmp_path, monkeypatch):
    """A run killed before its end (its end's writes never happen) leaves the summary of
    the run so far and the snapshots, every one whole."""
    rt, opened = _runtime(tmp_path, snapshot_every=0.5)
    seen = []

    def killed(*a, **k):          # what a kill leaves: the writes made during the run
        seen.append(json.loads((tmp_path / "summary.json").read_text()))
        for r in rt.readers:
            r.stop()
        if rt.depth_worker is not None:
            rt.depth_worker.close()
    monkeypatch.setattr(rt, "_finish", killed)
    try:
        rt.run(2.0)
    finally:
        opened.close()
    d = seen[0]
    assert d["stopped"].startswith("running") and d["steps"] >= 10
    assert d["duration_s"] > 1.0 and "stage_ms" in d
    from impep.bvm.snapshot import load_snapshot
    snaps = sorted(tmp_path.glob("map_*.npz"))
    assert len(snaps) >= 3
    for p in snaps:
        load_snapshot(p)
    assert not list(tmp_path.glob(".*.part"))


def test_a_full_disk_mid_run_ends_it_saying_so_and_keeps_what_was_written(tmp_path,
                                                                           monkeypatch):
    import impep.bvm.snapshot as snap
    real = snap.np.savez_compressed
    calls = {"n": 0}

    def savez(fh, **arrays):
        calls["n"] += 1
        if calls["n"] > 2:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(fh, **arrays)
    monkeypatch.setattr(snap.np, "savez_compressed", savez)
    rt, opened = _runtime(tmp_path, snapshot_every=0.5)
    try:
        s = rt.run(5.0)
    finally:
        opened.close()
    assert s.failed and s.stopped.startswith("no space left on ")
    assert str(tmp_path) in s.stopped and "free space or choose another --out" in s.stopped
    assert s.duration_s < 2.0                          # it stopped at the failed write
    d = json.loads((tmp_path / "summary.json").read_text())   # the last whole one
    assert d["stopped"].startswith("running") and d["steps"] > 0
    assert len(list(tmp_path.glob("map_0*.npz"))) == 2
    assert not list(tmp_path.glob(".*.part"))
    assert opened.ptu.closed                           # devices closed, PTU halted


def test_write_atomic_keeps_the_old_file_when_a_write_fails(tmp_path):
    from impep.bvm.snapshot import OutputError, write_atomic, write_json

    p = write_json(tmp_path / "summary.json", {"a": 1})

    def fail(fh):
        fh.write(b"{half")
        raise OSError(errno.ENOSPC, "No space left on device")
    with pytest.raises(OutputError, match="no space left on .*summary.json"):
        write_atomic(p, fail)
    assert json.loads(p.read_text()) == {"a": 1}
    assert [q.name for q in tmp_path.iterdir()] == ["summary.json"]


def _tmpfs(path: Path, size: str) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)],
                       capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.decode().strip()[:80]})")
    return path


@pytest.mark.slow
def test_the_sweep_on_a_really_full_disk_says_so_and_keeps_its_journal(tmp_path):
    """A 9 MB tmpfs (past the 8 MB check) filled by the journal's raw recordings: exit 1,
    'no space left on …journal.sqlite', the measurements journaled before are kept."""
    mnt = _tmpfs(tmp_path / "mnt", "9m")
    try:
        out = mnt / "sweep"
        r = subprocess.run([sys.executable, "-m", "impep.cli.calibrate", "binaural", "--fake",
                            "--out", str(out), "--keep-raw"], capture_output=True, text=True,
                           timeout=1800)
        last = r.stderr.strip().splitlines()[-1]
        assert r.returncode == 1, r.stderr[-2000:]
        assert "no space left on" in last and "journal.sqlite" in last, last
        assert "Traceback" not in r.stderr and "unexpected" not in r.stderr
        import sqlite3
        db = sqlite3.connect(out / "journal.sqlite")
        n = db.execute("SELECT COUNT(*) FROM measurements").fetchone()[0]
        db.close()                        # (an open file keeps the tmpfs busy)
        assert n > 10 and f"the {n} measurements journaled so far are kept" in last, last
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


def test_a_full_journal_disk_is_said_as_such(tmp_path, monkeypatch):
    """(SQLite reporting SQLITE_FULL, as on a full disk: the rollback it already did is not
    repeated, the message says what happened.)"""
    import sqlite3

    from impep.calibration.binaural_plan import SweepPlan
    from impep.calibration.journal import Journal, JournalFull
    from impep.config import RigConfig

    rig = RigConfig()
    plan = SweepPlan.from_config(rig.binaural_calibration, rig.audio.samplerate)
    j = Journal(tmp_path / "journal.sqlite", plan, {"r": 1}, create=True, seed=5)

    class FullDb:
        def __init__(self, db):
            self.db = db

        def __getattr__(self, name):
            return getattr(self.db, name)

        def execute(self, sql, *a):
            if sql.startswith("INSERT") or sql.startswith("DELETE"):
                exc = sqlite3.OperationalError("database or disk is full")
                exc.sqlite_errorcode = sqlite3.SQLITE_FULL
                raise exc
            return self.db.execute(sql, *a)
    j.db = FullDb(j.db)
    with pytest.raises(JournalFull, match=r"no space left on .*journal.sqlite: free space "
                                          r"or choose another --out; the 0 measurements"):
        j.discard(3)
    j.close()
    j2 = Journal(tmp_path / "journal.sqlite", plan, {"r": 1}, create=False)
    assert j2.seed == 5                      # a resumed journal keeps the stimuli's seed
    j2.close()


def test_impep_run_exit_1_line_on_a_full_disk(tmp_path, monkeypatch, capsys):
    """The CLI's line for an OutputError at run time."""
    from impep.bvm.snapshot import OutputError
    from impep.cli.common import run_main
    import argparse

    def body(args):
        raise OutputError.of(OSError(errno.ENOSPC, "No space"), tmp_path / "map.npz")
    rc = run_main("impep-run", body, argparse.ArgumentParser(), [])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and err == (f"impep-run: no space left on {tmp_path / 'map.npz'}: free "
                               f"space or choose another --out")

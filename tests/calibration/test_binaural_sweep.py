"""The binaural sweep: the plan, the journal, and a sweep that survives kills and faults."""

import math
import os
import signal
import sqlite3
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from impep.calibration.binaural import run_binaural
from impep.calibration.binaural_plan import SweepPlan, stimulus
from impep.calibration.binaural_table import BinauralTable
from impep.calibration.journal import Journal, JournalError
from impep.config import RigConfig, parse_rig

SMALL_RIG = """
[binaural_calibration]
distances_m = [0.5, 2.0]
azimuth_step_deg = 30
azimuth_count = 3
elevation_step_deg = 10
elevation_count = 2
repetitions = 2
"""


def small_rig():
    return parse_rig(SMALL_RIG, "small.toml")


def test_the_seeds_plan():
    plan = SweepPlan.from_config(RigConfig().binaural_calibration)
    assert plan.size == 10_800 and plan.shape == (2, 45, 6, 20)
    assert math.degrees(plan.azimuths[-1]) == pytest.approx(88.0)
    assert [round(math.degrees(e)) for e in plan.elevations] == [-25, -15, -5, 5, 15, 25]
    ms = list(plan.measurements())
    assert [m.index for m in ms] == list(range(10_800))
    assert len({(m.cell, m.repetition) for m in ms}) == 10_800
    # serpentine: the next elevation starts where the last one ended
    per_el = 45 * 20
    assert ms[per_el - 1].azimuth_index == ms[per_el].azimuth_index == 44
    # 1 s stimulus + 1 s pause: about 3 h per distance, as Pinho et al. say
    assert plan.estimated_seconds(plan.session_size()) / 3600 == pytest.approx(3.0, rel=0.05)
    # the PTU-46's tilt range holds Pinho et al.'s elevations: nothing unreachable
    assert plan.unreachable(((-2.77, 2.77), (-0.81, 0.54))) == []


def test_unreachable_positions_are_found_before_the_sweep():
    plan = SweepPlan.from_config(RigConfig().binaural_calibration)
    bad = plan.unreachable(((-2.77, 2.77), (-0.2, 0.2)))   # tilt only ±11.5°
    assert len(bad) == 2 * 45 * 4                               # the ±15°, ±25° rows
    assert {round(math.degrees(abs(t))) for _, _, t in bad} == {15, 25}


def test_stimulus_is_seeded_by_cell_and_repetition():
    plan = SweepPlan.from_config(small_rig().binaural_calibration)
    a, b = list(plan.measurements())[:2]
    assert np.array_equal(stimulus(plan, a, 1), stimulus(plan, a, 1))
    assert not np.array_equal(stimulus(plan, a, 1), stimulus(plan, b, 1))
    assert len(stimulus(plan, a, 1)) == 44100


def _journal(tmp_path, plan=None, rig=None, create=True):
    plan = plan or SweepPlan.from_config(small_rig().binaural_calibration)
    return Journal(tmp_path / "journal.sqlite", plan, rig or {"r": 1}, create=create)


def test_journal_refuses_another_plan_or_rig(tmp_path):
    _journal(tmp_path).close()
    other = SweepPlan.from_config(replace(small_rig().binaural_calibration, repetitions=3))
    with pytest.raises(JournalError, match="another plan.*repetitions"):
        _journal(tmp_path, plan=other, create=False)
    with pytest.raises(JournalError, match="another rig.*r"):
        _journal(tmp_path, rig={"r": 2}, create=False)
    with pytest.raises(JournalError, match="already exists.*--resume"):
        _journal(tmp_path)
    with pytest.raises(JournalError, match="no journal to resume"):
        Journal(tmp_path / "none.sqlite", other, {}, create=False)


def test_journal_refuses_a_non_sqlite_and_a_truncated_file(tmp_path):
    p = tmp_path / "journal.sqlite"
    p.write_text("these are my notes, not a journal\n")
    with pytest.raises(JournalError, match="not an SQLite journal"):
        _journal(tmp_path, create=False)
    j = _journal(tmp_path / "x" if (tmp_path / "x").mkdir() is None else tmp_path)
    j.close()
    full = (tmp_path / "x" / "journal.sqlite").read_bytes()
    p.write_bytes(full[:len(full) // 3])                        # cut mid-page
    with pytest.raises(JournalError, match="truncated|not a usable journal"):
        _journal(tmp_path, create=False)


def run_cli(args, **kw):
    return subprocess.Popen([sys.executable, "-m", "impep.cli.calibrate", "binaural", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def journal_count(path: Path) -> int:
    try:
        db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=0.2)
        try:
            return db.execute("SELECT COUNT(*) FROM measurements").fetchone()[0]
        finally:
            db.close()
    except sqlite3.Error:
        return 0


def test_sigkill_and_resume_give_the_uninterrupted_table(tmp_path):
    rig = tmp_path / "small.toml"
    rig.write_text(SMALL_RIG)
    total = 2 * 3 * 2 * 2
    ref = tmp_path / "ref"
    p = run_cli(["--config", str(rig), "--out", str(ref)])
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    ref_table = BinauralTable.load(ref / "binaural_table.npz")

    run = tmp_path / "run"
    rng = np.random.default_rng(5)
    kills = sorted(rng.choice(np.arange(2, total - 2), size=3, replace=False))
    for k, at in enumerate(kills):
        args = ["--config", str(rig), "--out", str(run)] + (["--resume"] if k else [])
        p = run_cli(args)
        deadline = time.monotonic() + 240
        while journal_count(run / "journal.sqlite") < at and p.poll() is None:
            assert time.monotonic() < deadline
            time.sleep(0.01)
        p.send_signal(signal.SIGKILL)
        p.communicate(timeout=30)
        assert journal_count(run / "journal.sqlite") >= at
    p = run_cli(["--config", str(rig), "--out", str(run), "--resume"])
    out, err = p.communicate(timeout=300)
    assert p.returncode == 0, err
    db = sqlite3.connect(run / "journal.sqlite")
    rows = db.execute("SELECT distance, azimuth, elevation, repetition FROM measurements").fetchall()
    assert len(rows) == total and len(set(rows)) == total          # every one exactly once
    table = BinauralTable.load(run / "binaural_table.npz")
    for name in ("tau_mean", "tau_std", "ild_mean", "ild_std", "counts"):
        assert np.array_equal(getattr(table, name), getattr(ref_table, name)), name


def test_ctrl_c_finishes_the_measurement_and_says_how_to_resume(tmp_path):
    rig = tmp_path / "small.toml"
    rig.write_text(SMALL_RIG)
    out_dir = tmp_path / "run"
    p = run_cli(["--config", str(rig), "--out", str(out_dir)])
    deadline = time.monotonic() + 240
    while journal_count(out_dir / "journal.sqlite") < 3:
        assert time.monotonic() < deadline and p.poll() is None
        time.sleep(0.01)
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 1
    last = err.strip().splitlines()[-1]
    assert "stopped on request" in last and "--resume" in last
    kept = journal_count(out_dir / "journal.sqlite")
    assert 3 <= kept < 24


def test_cli_bad_usage_exits_2(tmp_path):
    p = run_cli(["--fake"])
    _, err = p.communicate(timeout=60)
    assert p.returncode == 2 and "--out" in err
    (tmp_path / "file").write_text("x")
    p = run_cli(["--fake", "--out", str(tmp_path / "file")])
    _, err = p.communicate(timeout=60)
    assert p.returncode == 2 and "not a directory" in err


def test_ptu_that_stops_answering_stops_the_sweep_keeping_the_measurements(tmp_path,
                                                                         monkeypatch):
    import impep.calibration.binaural as binaural

    made = {}
    real = binaural.FakeRig

    class Rig(real):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            made["rig"] = self

    monkeypatch.setattr(binaural, "FakeRig", Rig)
    from impep.calibration import binaural_sweep
    orig = binaural_sweep.BinauralSweep._record

    def record(self, m, pan, tilt, result):
        if m.index == 5:     # the unit goes silent after five measurements
            made["rig"].ptu.fake.emulator.faults.disconnected = True
            made["rig"].ptu.timeout = 0.2
        return orig(self, m, pan, tilt, result)

    monkeypatch.setattr(binaural_sweep.BinauralSweep, "_record", record)
    outcome = run_binaural(small_rig(), fake=True, out=tmp_path, localisation_sources=0)
    assert not outcome.complete
    assert "PTU stopped answering" in outcome.stopped and "--resume" in outcome.stopped
    assert 5 <= outcome.measured < 24
    j = sqlite3.connect(tmp_path / "journal.sqlite")
    assert j.execute("SELECT COUNT(*) FROM measurements").fetchone()[0] == outcome.measured


def test_full_disk_stops_with_everything_kept(tmp_path, monkeypatch):
    from impep.calibration import journal as journal_mod

    orig = journal_mod.Journal.commit
    calls = {"n": 0}

    def commit(self, record):
        calls["n"] += 1
        if calls["n"] == 7:
            raise sqlite3.OperationalError("database or disk is full")
        return orig(self, record)

    monkeypatch.setattr(journal_mod.Journal, "commit", commit)
    outcome = run_binaural(small_rig(), fake=True, out=tmp_path, localisation_sources=0)
    assert "disk is full" in outcome.stopped and "6 measurements are kept" in outcome.stopped


def test_audio_overrun_retries_that_measurement(tmp_path, monkeypatch):
    from impep.fakes import audio as fake_audio

    orig = fake_audio.FakeAudio._playrec
    calls = {"n": 0}

    def playrec(self, signal, timeout):
        calls["n"] += 1
        if calls["n"] == 4:
            self.stats.overruns += 1        # the interface reports an overrun this time
        return orig(self, signal, timeout)

    monkeypatch.setattr(fake_audio.FakeAudio, "_playrec", playrec)
    outcome = run_binaural(small_rig(), fake=True, out=tmp_path, localisation_sources=0)
    assert outcome.complete
    s = outcome.sessions[0]
    assert s["retries"] == 1 and any("overrun" in w for w in s["warnings"])


def test_a_stimulus_nobody_heard_is_measured_again(tmp_path, monkeypatch):
    import impep.calibration.binaural as binaural

    real = binaural._cue_function
    calls = {"n": 0}

    def cue_function(fs):
        f = real(fs)

        def cues(rec, fs2):
            c = f(rec, fs2)
            calls["n"] += 1
            if calls["n"] == 3:                  # the third recording: nothing heard
                return replace(c, active=False)
            return c
        return cues

    monkeypatch.setattr(binaural, "_cue_function", cue_function)
    outcome = run_binaural(small_rig(), fake=True, out=tmp_path, localisation_sources=0)
    assert outcome.complete
    s = outcome.sessions[0]
    assert any("did not hear" in w for w in s["warnings"]) and s["retries"] == 1
    db = sqlite3.connect(tmp_path / "journal.sqlite")
    assert db.execute("SELECT COUNT(*) FROM measurements WHERE tau IS NULL").fetchone()[0] == 0
    assert db.execute("SELECT COUNT(*) FROM measurements WHERE raw IS NOT NULL").fetchone()[0] == 0


def test_a_recording_whose_cues_were_not_in_is_completed_on_resume(tmp_path):
    from impep.calibration.binaural import _rig_identity
    from impep.calibration.journal import Record, encode_raw
    from impep.fakes.audio import open_fake_audio
    from impep.fakes.sim.world import World

    rig = small_rig()
    plan = SweepPlan.from_config(rig.binaural_calibration)
    j = Journal(tmp_path / "journal.sqlite", plan, _rig_identity(rig, True), create=True)
    m = next(plan.measurements())
    audio = open_fake_audio(world=World())
    rec = audio.playrec(stimulus(plan, m, 0))
    audio.close()
    j.commit(Record(m, 0.0, 0.0, 0.0, 0.0, (1.0, 0.0, 0.0), None, None, None, False,
                    raw=encode_raw(rec)))
    j.close()
    outcome = run_binaural(rig, fake=True, out=tmp_path, resume=True, localisation_sources=0)
    assert outcome.complete
    db = sqlite3.connect(tmp_path / "journal.sqlite")
    tau = db.execute("SELECT tau FROM measurements WHERE idx = ?", (m.index,)).fetchone()[0]
    assert tau is not None and abs(tau) < 1e-4

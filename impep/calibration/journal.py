"""The sweep's journal: every measurement committed before the next one starts.

SQLite in WAL mode with ``synchronous=FULL``: a transaction that returned is on disk, so a
power cut or SIGKILL loses at most the measurement in flight. One row per measurement,
unique on (distance, azimuth, elevation, repetition), so a resumed sweep can never hold a
measurement twice. The plan and the rig are stored with the journal; ``--resume`` refuses a
journal whose plan or rig differs, saying which.

Schema (version 1)::

    meta(key TEXT PRIMARY KEY, value TEXT)            format, version, plan (JSON),
                                                      plan_fingerprint, rig (JSON), created
    measurements(idx INTEGER PRIMARY KEY,             the plan's order
                 distance INTEGER, azimuth INTEGER, elevation INTEGER, repetition INTEGER,
                 t_wall REAL, t_clock REAL,            time of the measurement (s)
                 pan REAL, tilt REAL,                  the PTU's reported angles (rad)
                 src_rho REAL, src_theta REAL, src_phi REAL,  the source in {E} (m, rad)
                 tau REAL,                             ITD (s, left minus right); NULL while
                                                       the cues are being extracted
                 ild BLOB,                             ILDs, float64 little-endian (dB)
                 coherence BLOB,                       float64 per channel
                 active INTEGER, overruns INTEGER, attempts INTEGER,
                 raw BLOB,                             zlib of int16 PCM (n, 2): the
                                                       recording, kept until its cues are in
                                                       (for good with --keep-raw)
                 UNIQUE(distance, azimuth, elevation, repetition))
    events(t_wall REAL, level TEXT, message TEXT)     warnings and stops, as they happened
"""

from __future__ import annotations

import errno
import json
import shutil
import sqlite3
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from .binaural_plan import Measurement, SweepPlan

FORMAT = "impep-binaural-journal"
VERSION = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta(key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS measurements(
    idx INTEGER PRIMARY KEY, distance INTEGER NOT NULL, azimuth INTEGER NOT NULL,
    elevation INTEGER NOT NULL, repetition INTEGER NOT NULL, t_wall REAL, t_clock REAL,
    pan REAL, tilt REAL, src_rho REAL, src_theta REAL, src_phi REAL, tau REAL,
    ild BLOB, coherence BLOB, active INTEGER, overruns INTEGER, attempts INTEGER,
    raw BLOB, UNIQUE(distance, azimuth, elevation, repetition));
CREATE TABLE IF NOT EXISTS events(t_wall REAL, level TEXT, message TEXT);
"""


class JournalError(Exception):
    """A journal that cannot be used; the message says why and what to do."""


class JournalFull(JournalError):
    """The journal's disk is full: what was committed before is kept."""


def _disk_full(exc: BaseException, path: Path) -> bool:
    """``exc`` (from SQLite or the OS) means no space is left where ``path`` lives."""
    if isinstance(exc, OSError):
        return exc.errno in (errno.ENOSPC, errno.EDQUOT)
    code = getattr(exc, "sqlite_errorcode", None)
    if code == sqlite3.SQLITE_FULL or "disk is full" in str(exc):
        return True
    # a failed write of the WAL can surface as an I/O error: the free space decides
    if code is not None and code & 0xFF == sqlite3.SQLITE_IOERR:
        try:
            return shutil.disk_usage(path.parent).free < (1 << 20)
        except OSError:
            return False
    return False


def no_space_message(path: Path, kept: str = "") -> str:
    return f"no space left on {path}: free space or choose another --out{kept}"


@dataclass(frozen=True)
class Record:
    """One measurement as journaled."""

    m: Measurement
    t_wall: float
    t_clock: float
    pan: float
    tilt: float
    source: tuple[float, float, float]
    tau: float | None            # None: recorded, cues not extracted yet
    ild: np.ndarray | None
    coherence: np.ndarray | None
    active: bool
    overruns: int = 0
    attempts: int = 1
    raw: bytes | None = None


def to_pcm(recording: np.ndarray) -> np.ndarray:
    """A (n, 2) float recording (full scale ±1) as the journal keeps it: int16 PCM."""
    return np.clip(np.round(np.asarray(recording) * 32767.0), -32768, 32767).astype("<i2")


def from_pcm(pcm: np.ndarray) -> np.ndarray:
    """int16 PCM (n, 2) → float32 full scale: what the cues are extracted from."""
    return pcm.astype(np.float32) / 32767


def encode_raw(recording: np.ndarray, level: int = 1) -> bytes:
    """zlib stream of the int16 PCM of a (n, 2) float recording (or of :func:`to_pcm`'s
    output). ``level`` 0 stores it uncompressed inside the stream (what the sweep does with a
    recording it drops once its cues are in: noise-like audio compresses little, so the
    time is not worth it); the stream reads back the same way whatever the level."""
    pcm = recording if recording.dtype == np.dtype("<i2") else to_pcm(recording)
    return zlib.compress(pcm.tobytes(), level)


def decode_raw(blob: bytes) -> np.ndarray:
    return from_pcm(np.frombuffer(zlib.decompress(blob), "<i2").reshape(-1, 2))


class Journal:
    """Open (``create=True``: new) a journal file for a plan and a rig description."""

    def __init__(self, path: str | Path, plan: SweepPlan, rig: dict, *, create: bool,
                 seed: int | None = None) -> None:
        self.path = Path(path)
        self.plan = plan
        self.seed = seed       # the stimuli's seed; a resumed journal's own (meta "seed")
        if create and self.path.exists():
            raise JournalError(f"{self.path} already exists: continue it with --resume, or "
                               f"choose another --out")
        if not create and not self.path.exists():
            raise JournalError(f"{self.path}: no journal to resume (run without --resume to "
                               f"start a sweep)")
        if not create:
            self._check_header()
        try:
            self.db = sqlite3.connect(str(self.path), timeout=5.0, isolation_level=None)
            self._deferred: list[tuple[str, tuple]] = []   # completions for the next commit
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("PRAGMA synchronous=FULL")
            self.db.executescript(_SCHEMA)
        except (sqlite3.DatabaseError, OSError) as exc:
            if _disk_full(exc, self.path):
                raise JournalFull(no_space_message(self.path)) from None
            raise JournalError(f"{self.path} is not a usable journal ({exc}); it may be "
                               f"truncated or another file: move it aside and start again, "
                               f"or restore it from a backup") from None
        if create:
            try:
                self._write_meta(rig)
            except sqlite3.Error as exc:
                raise self._failure(exc) from None
        else:
            self._check_meta(rig)
            stored = self.meta().get("seed")
            if stored is not None:
                self.seed = int(stored)

    # ------------------------------------------------------------------ header checks
    def _check_header(self) -> None:
        with open(self.path, "rb") as f:
            head = f.read(16)
        if head != b"SQLite format 3\x00":
            raise JournalError(f"{self.path} is not an SQLite journal (wrong file?): give the "
                               f"journal.sqlite that impep-calibrate binaural wrote")

    def _write_meta(self, rig: dict) -> None:
        rows = {"format": FORMAT, "version": str(VERSION),
                "plan": json.dumps(self.plan.as_dict(), sort_keys=True),
                "plan_fingerprint": self.plan.fingerprint(),
                "rig": json.dumps(rig, sort_keys=True), "created": time.strftime("%FT%T%z")}
        if self.seed is not None:
            rows["seed"] = str(int(self.seed))
        with self.db:
            self.db.execute("BEGIN")
            self.db.executemany("INSERT INTO meta VALUES (?, ?)", rows.items())

    def meta(self) -> dict[str, str]:
        try:
            return dict(self.db.execute("SELECT key, value FROM meta"))
        except sqlite3.DatabaseError as exc:
            raise JournalError(f"{self.path}: cannot read the journal ({exc}); it may be "
                               f"truncated") from None

    def _check_meta(self, rig: dict) -> None:
        meta = self.meta()
        if meta.get("format") != FORMAT:
            raise JournalError(f"{self.path} is an SQLite file but not a binaural journal")
        if int(meta.get("version", "0")) != VERSION:
            raise JournalError(f"{self.path}: journal version {meta.get('version')} (this "
                               f"impep reads version {VERSION})")
        if meta.get("plan_fingerprint") != self.plan.fingerprint():
            theirs = json.loads(meta.get("plan", "{}"))
            ours = self.plan.as_dict()
            diff = sorted(k for k in set(theirs) | set(ours) if theirs.get(k) != ours.get(k))
            raise JournalError(f"{self.path} was recorded with another plan (differs in "
                               f"{', '.join(diff)}): resume with the rig file it was started "
                               f"with, or start a new sweep in another --out")
        theirs = json.loads(meta.get("rig", "{}"))
        diff = sorted(k for k in set(theirs) | set(rig) if theirs.get(k) != rig.get(k))
        if diff:
            raise JournalError(f"{self.path} was recorded on another rig (differs in "
                               f"{', '.join(diff)}): resume on the same rig, or start anew")

    # ------------------------------------------------------------------ writing
    def commit(self, r: Record) -> None:
        """Write one measurement durably (one transaction; returns when it is on disk)."""
        row = (r.m.index, r.m.distance_index, r.m.azimuth_index, r.m.elevation_index,
               r.m.repetition, r.t_wall, r.t_clock, r.pan, r.tilt, *r.source, r.tau,
               None if r.ild is None else np.asarray(r.ild, "<f8").tobytes(),
               None if r.coherence is None else np.asarray(r.coherence, "<f8").tobytes(),
               int(r.active), r.overruns, r.attempts, r.raw)
        self._transaction([("INSERT INTO measurements VALUES "
                            "(?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)", row)])

    def _transaction(self, statements: list[tuple[str, tuple]]) -> None:
        """The deferred completions and ``statements`` in one transaction (on disk when it
        returns: synchronous=FULL)."""
        todo = self._deferred + statements
        try:
            self.db.execute("BEGIN IMMEDIATE")
            for sql, args in todo:
                self.db.execute(sql, args)
            self.db.execute("COMMIT")
        except BaseException as exc:
            # SQLite rolls back by itself on a full disk: a second rollback would fail and
            # hide the cause
            if self.db.in_transaction:
                try:
                    self.db.execute("ROLLBACK")
                except sqlite3.Error:
                    pass
            if isinstance(exc, sqlite3.Error):
                raise self._failure(exc) from None
            raise
        self._deferred = []

    def _failure(self, exc: sqlite3.Error) -> JournalError:
        """The one-line error for a failed write (a full disk said as such)."""
        if _disk_full(exc, self.path):
            try:
                n = self.count()
            except sqlite3.Error:
                n = None
            kept = "" if n is None else (f"; the {n} measurements journaled so far are kept "
                                         f"(continue with --resume)")
            return JournalFull(no_space_message(self.path, kept))
        return JournalError(f"{self.path}: cannot write the journal ({exc})")

    def complete(self, index: int, tau: float, ild: np.ndarray, coherence: np.ndarray,
                 keep_raw: bool, defer: bool = False) -> None:
        """Write the cues of a measurement already recorded (one transaction), or with
        ``defer`` in the next one (:meth:`commit`'s or :meth:`flush`'s): a deferred
        completion lost to a kill costs nothing, the recording is on disk and a resumed
        sweep extracts its cues again (:meth:`pending`); the sweep so pays one disk sync per
        measurement, not two."""
        sql = ("UPDATE measurements SET tau = ?, ild = ?, coherence = ?, active = 1"
               + ("" if keep_raw else ", raw = NULL") + " WHERE idx = ?")
        self._deferred.append((sql, (float(tau), np.asarray(ild, "<f8").tobytes(),
                                     np.asarray(coherence, "<f8").tobytes(), int(index))))
        if not defer:
            self.flush()

    def flush(self) -> None:
        """Write the deferred completions now."""
        if self._deferred:
            self._transaction([])

    def discard(self, index: int) -> None:
        """Forget a measurement (its stimulus was not heard: it is measured again)."""
        self._transaction([("DELETE FROM measurements WHERE idx = ?", (int(index),))])

    def pending(self) -> list[tuple[int, bytes]]:
        """(index, raw recording) of the measurements recorded whose cues are not in."""
        self.flush()
        return list(self.db.execute(
            "SELECT idx, raw FROM measurements WHERE tau IS NULL ORDER BY idx"))

    def event(self, level: str, message: str) -> None:
        try:
            with self.db:
                self.db.execute("INSERT INTO events VALUES (?, ?, ?)",
                                (time.time(), level, message))
        except sqlite3.Error:
            pass   # an event that cannot be written (disk full) must not hide the cause

    # ------------------------------------------------------------------ reading
    def done(self) -> set[int]:
        """Plan indices already measured."""
        return {i for (i,) in self.db.execute("SELECT idx FROM measurements")}

    def count(self) -> int:
        """Measurements recorded (their cues in or not)."""
        return int(self.db.execute("SELECT COUNT(*) FROM measurements").fetchone()[0])

    def count_complete(self) -> int:
        """Measurements recorded with their cues."""
        self.flush()
        return int(self.db.execute(
            "SELECT COUNT(*) FROM measurements WHERE tau IS NOT NULL").fetchone()[0])

    def events(self) -> list[tuple[float, str, str]]:
        return list(self.db.execute("SELECT t_wall, level, message FROM events"))

    def records(self) -> Iterator[sqlite3.Row]:
        self.flush()
        cur = self.db.execute("SELECT * FROM measurements ORDER BY idx")
        cur.row_factory = sqlite3.Row
        yield from cur

    def cue_arrays(self, n_channels: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """τ (D, A, E, R), ILD (D, A, E, R, M) and the source directions (D, A, E, R, 3)
        (ρ, θ, φ); NaN where a measurement is missing."""
        self.flush()
        D, A, E, R = self.plan.shape
        tau = np.full((D, A, E, R), np.nan)
        ild = np.full((D, A, E, R, n_channels), np.nan)
        src = np.full((D, A, E, R, 3), np.nan)
        for row in self.records():
            if row["tau"] is None:
                continue
            key = (row["distance"], row["azimuth"], row["elevation"], row["repetition"])
            tau[key] = row["tau"]
            ild[key] = np.frombuffer(row["ild"], "<f8")
            src[key] = (row["src_rho"], row["src_theta"], row["src_phi"])
        return tau, ild, src

    def close(self) -> None:
        try:
            self.flush()
        except (sqlite3.Error, JournalError):
            pass
        try:
            self.db.close()
        except sqlite3.Error:
            pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

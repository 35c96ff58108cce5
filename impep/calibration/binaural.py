"""``impep-calibrate binaural``: the whole binaural calibration, from the plan to the table.

Files written into ``--out DIR``:

================================  ==========================================================
``journal.sqlite``                every measurement, committed as taken (:mod:`.journal`)
``binaural_table.npz``            the cue table of the measured quadrant
                                  (:mod:`.binaural_table`, what the BVM's auditory model
                                  loads; it expands the quadrant by symmetry itself)
``summary.json``                  plan, counts, timings, warnings, localisation figures
``report/*.png``                  with ``--report``: τ, ILD and σ pictures
``--sofa FILE``                   with the sweep stimulus: the measured responses as a SOFA
                                  ``SimpleFreeFieldHRIR`` file (:mod:`.hrir`, :mod:`.sofa`)
================================  ==========================================================

With the sweep stimulus the cue table is built as with noise, from the same recordings (the
cue extractor's ITD and ILDs of each sweep as recorded), not from the responses.
"""

from __future__ import annotations

import json
import functools
import math
import sys
import threading
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable, TextIO

import numpy as np

from .binaural_plan import Measurement, SweepPlan, stimulus, stimulus_level
from .binaural_sweep import BinauralSweep, Progress, SweepResult
from .binaural_table import BinauralTable
from .journal import Journal


class CalibrationUsageError(ValueError):
    """Bad usage for this rig (unreachable positions, a session that does not exist)."""


@dataclass
class BinauralOutcome:
    complete: bool
    measured: int
    total: int
    sessions: list[dict] = field(default_factory=list)
    table: str | None = None
    sofa: str | None = None
    stopped: str | None = None
    localisation: dict | None = None


#: where and how the sweep extracts a measurement's cues while the next ones play: two
#: recordings at a time, each in its own worker process (one thread each): no GIL shared with
#: the fake rig's renderer, SQLite and the PTU link, and two cores busy. Measured on the
#: seed plan with benchmarks/bench_calibration.py (--cue-mode, --cue-workers, --cue-threads).
CUE_WORKERS = 2
CUE_MODE = "process"
CUE_THREADS = 1


def _cue_function(samplerate: float, threads: int | None = None) -> Callable:
    """The sweep's cue function (``threads`` default ``CUE_THREADS``)."""
    from impep.audition import binaural_cues

    return functools.partial(binaural_cues, threads=CUE_THREADS if threads is None else threads)


def _rig_identity(rig, fake: bool) -> dict:
    """What must not change between a sweep and its resumption."""
    h = rig.head
    return {"fake": fake, "ptu": rig.devices.ptu if not fake else "fake://",
            "audio": rig.devices.audio if not fake else "fake://",
            "samplerate": rig.audio.samplerate, "mic_left_m": list(h.mic_left),
            "mic_right_m": list(h.mic_right), "tilt_axis_to_eyes_m": list(h.tilt_axis_to_eyes)}


class FakeRig:
    """The simulated head for the calibration: PTU and audio on one world, the loudspeaker
    placed "by hand" at each session's distance. The world is empty but for the room of the
    rig's scenario (``devices.scenario``), its walls and background: a real calibration is
    measured in the room the head works in, by the scenario's head (``head = "FILE.sofa"``:
    a measured head's responses) or the rigid sphere."""

    def __init__(self, rig, seed: int = 0) -> None:
        from dataclasses import replace

        from impep.drivers.rig_devices import open_from_rig
        from impep.fakes.sim.world import World, load_scenario

        scenario = load_scenario(rig.devices.scenario)
        self.scenario = scenario
        self.room = scenario.room
        # the scenario's room and head (a SOFA head's responses), nothing else of it
        self.world = World(replace(load_scenario("empty"), room=scenario.room,
                                   head=scenario.head, source_path=scenario.source_path),
                           geometry=rig.head_geometry(), seed=seed,
                           samplerate=rig.audio.samplerate)
        self.ptu = open_from_rig(rig, "ptu", url="fake://", world=self.world)
        try:
            self.audio = open_from_rig(rig, "audio", url="fake://", world=self.world)
        except BaseException:
            self.ptu.close()
            raise

    def place_source(self, distance: float) -> np.ndarray:
        p = np.array([0.0, 0.0, float(distance)])
        if self.room is not None and not self.room.contains(p, 0.05):
            raise CalibrationUsageError(
                f"{self.scenario.source_path}: room: the loudspeaker {distance:g} m ahead of "
                f"the pan-tilt base lies outside the room (head at "
                f"{self.room.origin.tolist()} m in a room of {self.room.size.tolist()} m); "
                f"allowed: inside, 5 cm from the walls (move room.head or shorten the plan's "
                f"distances)")
        self.audio.speaker_position = p
        return p

    def close(self) -> None:
        self.audio.close()
        self.ptu.close()


def run_binaural(rig, *, fake: bool, out: Path, resume: bool = False,
                 sessions: list[int] | None = None, keep_raw: bool = False,
                 report: bool = False, seed: int = 0, stop: threading.Event | None = None,
                 stream: TextIO | None = None, ask: Callable[[str], None] | None = None,
                 localisation_sources: int = 40, sofa: Path | None = None
                 ) -> BinauralOutcome:
    """Run (or resume) the sweep; write the table when every measurement is in.

    ``sessions``: distance indices to run (default all); ``ask(prompt)`` is called before a
    live session so the operator can move the loudspeaker (not used on the fake). ``sofa``:
    with a sweep plan, write the measured responses there too (the recordings are then
    journaled: ``keep_raw``).
    """
    stream = stream if stream is not None else sys.stderr
    from impep.drivers.registry import scheme_of
    fakes = [scheme_of(u) == "fake" for u in (rig.devices.ptu, rig.devices.audio)]
    if not fake and any(fakes):
        if not all(fakes):
            raise CalibrationUsageError(
                "devices.ptu and devices.audio must both be real or both be fake:// (the "
                "simulated loudspeaker is heard only by the simulated head)")
        fake = True     # a rig file describing the simulated rig
    plan = SweepPlan.from_config(rig.binaural_calibration, rig.audio.samplerate)
    if sofa is not None:
        if plan.stimulus_type != "sweep":
            raise CalibrationUsageError(f"--sofa {sofa}: the responses need the sweep "
                                        f"stimulus: add --stimulus sweep (or set "
                                        f"binaural_calibration.stimulus_type = \"sweep\")")
        keep_raw = True
    sessions = list(range(len(plan.distances))) if sessions is None else sessions
    for s in sessions:
        if not 0 <= s < len(plan.distances):
            raise CalibrationUsageError(f"session {s + 1} does not exist: the plan has "
                                        f"{len(plan.distances)} distance(s)")
    out.mkdir(parents=True, exist_ok=True)
    journal = Journal(out / "journal.sqlite", plan, _rig_identity(rig, fake), create=not resume,
                      seed=seed)
    seed = journal.seed if journal.seed is not None else seed   # a resumed sweep keeps its own
    devices = None
    outcome = BinauralOutcome(False, 0, plan.size)
    try:
        if fake:
            devices = FakeRig(rig, seed)
            ptu, audio = devices.ptu, devices.audio
        else:
            from impep.drivers.rig_devices import open_from_rig
            ptu = open_from_rig(rig, "ptu")
            audio = open_from_rig(rig, "audio")
        bad = plan.unreachable(ptu.limits)
        if bad:
            cells = "; ".join(f"az {math.degrees(plan.azimuths[m.azimuth_index]):g} el "
                              f"{math.degrees(plan.elevations[m.elevation_index]):g} deg needs "
                              f"pan {math.degrees(p):.1f} tilt {math.degrees(t):.1f}"
                              for m, p, t in bad[:5])
            raise CalibrationUsageError(
                f"{len(bad)} plan position(s) lie outside the PTU's limits ({cells}"
                f"{' ...' if len(bad) > 5 else ''}): narrow binaural_calibration's azimuths "
                f"or elevations")
        print(f"plan: {plan.describe()}; journal {journal.path} "
              f"({journal.count()} already measured)", file=stream)
        cues = _cue_function(audio.samplerate)
        for s in sessions:
            d = plan.distances[s]
            complete = journal.done() - {i for i, _ in journal.pending()}
            session_todo = [m for m in plan.measurements(s) if m.index not in complete]
            if not session_todo:
                outcome.sessions.append({"distance_m": d, "measured": 0, "complete": True})
                continue
            if fake:
                source = devices.place_source(d)
            else:
                if ask is not None:
                    ask(f"place the loudspeaker {d:g} m in front of the pan-tilt base, facing "
                        f"it, then press Enter")
                source = np.array([0.0, 0.0, d])
            progress = Progress(plan, plan.session_size(), plan.session_size() -
                                len(session_todo), stream)
            sweep = BinauralSweep(plan, journal, ptu, audio, geometry=rig.head_geometry(),
                                  source_position=source, cues=cues, seed=seed,
                                  keep_raw=keep_raw, progress=progress, stop=stop,
                                  cue_workers=CUE_WORKERS, cue_mode=CUE_MODE)
            res: SweepResult = sweep.run(s)
            progress.close()
            outcome.measured += res.measured
            outcome.sessions.append({"distance_m": d, "measured": res.measured,
                                     "complete": res.stopped is None, "wall_s": res.wall_s,
                                     "clock_s": res.clock_s, "retries": res.retries,
                                     "warnings": res.warnings,
                                     "rate_per_s": res.measured / max(res.wall_s, 1e-9)})
            print(f"session {s + 1} ({d:g} m): {res.measured} measured in {res.wall_s:.1f} s "
                  f"wall ({res.measured / max(res.wall_s, 1e-9):.1f}/s), "
                  f"{res.clock_s / 3600:.2f} h of {'simulated' if fake else 'real'} time, "
                  f"{res.retries} retried, {len(res.warnings)} warning(s)", file=stream)
            if res.stopped:
                outcome.stopped = res.stopped
                break
        done = journal.count_complete()
        outcome.complete = done == plan.size
        if outcome.complete:
            table = build_table(journal, plan, audio.samplerate, rig)
            outcome.table = str(table.save(out / "binaural_table.npz"))
            if report:
                from .binaural_report import write_report
                write_report(table, out / "report")
            if sofa is not None:
                outcome.sofa = str(write_measured_sofa(journal, plan, rig, devices, sofa))
            if fake and localisation_sources > 0:
                outcome.localisation = localisation_check(devices, plan, table, cues,
                                                          localisation_sources, seed)
        elif outcome.stopped is None and set(sessions) != set(range(len(plan.distances))):
            outcome.stopped = (f"{done} of {plan.size} measured: run the other session(s) "
                               f"with --resume --session N to complete the table")
    finally:
        if devices is not None:
            devices.close()
        elif "ptu" in locals():
            for dev in (locals().get("audio"), ptu):
                if dev is not None:
                    dev.close()
        journal.close()
    (out / "summary.json").write_text(json.dumps(asdict(outcome), indent=2, default=float))
    return outcome


def room_description(rig, devices: "FakeRig | None", windowed: bool = False) -> str:
    """The room the sweep was measured in, for the SOFA file: the rig file's
    ``binaural_calibration.room``, else the fake's scenario's ``[room]``, else free field;
    ``windowed``: the responses were cut to their direct part."""
    text = rig.binaural_calibration.room
    if text:
        return text
    room = devices.room if devices is not None else None
    if room is None:
        return "free field"
    return (f"simulated room (scenario {devices.scenario.name}): "
            f"{' x '.join(f'{v:g}' for v in room.size)} m, RT60 {room.rt60:g} s, the "
            f"pan-tilt axes at {', '.join(f'{v:g}' for v in room.origin)} m from its corner; "
            + ("each response cut to its direct part, before the room's first reflection"
               if windowed else "the responses hold the reflections within their length"))


def write_measured_sofa(journal: Journal, plan: SweepPlan, rig, devices: "FakeRig | None",
                        path: Path) -> Path:
    """The journal's responses (:func:`.hrir.hrir_set`) as a SOFA file at ``path``: on the
    fake, divided by its loudspeaker's level (pressure at 1 m per full-scale output), so
    they are the head's own; on a real rig the chain's (full scale in per full scale out)."""
    from .hrir import direct_part, hrir_set
    from .sofa import write_sofa

    gain = 1.0
    if devices is not None:
        gain = devices.audio.renderer.amplitude(devices.audio.speaker_spl)
    source_pt = {d: np.array([0.0, 0.0, dist]) for d, dist in enumerate(plan.distances)}
    geometry = rig.head_geometry()
    try:
        hrirs = hrir_set(journal, plan, geometry, source_pt, gain=gain)
    except ValueError as exc:           # a journal resumed from a sweep that dropped them
        raise CalibrationUsageError(str(exc)) from None
    keep = direct_windows(rig, devices, geometry, source_pt)
    if keep is not None:
        hrirs = replace(hrirs, irs=direct_part(hrirs.irs, hrirs.samplerate,
                                               keep[hrirs.cells[:, 0]]))
    units = ("pressure per the loudspeaker's pressure at 1 m" if devices is not None
             else "full scale in per full scale out")
    cut = ("the whole response" if keep is None else
           "each response's direct part: " + ", ".join(
               f"{keep[d] * 1e3:.2f} ms after the direct sound at {dist:g} m"
               for d, dist in enumerate(plan.distances)) + " (then faded out and zero)")
    return write_sofa(path, hrirs, room=room_description(rig, devices, windowed=keep is not None),
                      comment=f"plan: {plan.describe()}; responses from the stimulus's start "
                              f"(flight time included), {units}; {cut}")


def direct_windows(rig, devices: "FakeRig | None", geometry,
                   source_pt: dict[int, np.ndarray]) -> np.ndarray | None:
    """How long after the direct sound (s) each distance's responses are kept (see
    :func:`.hrir.direct_part`), or None for the whole responses: the rig file's
    ``binaural_calibration.hrir_window_s``; without it, on the fake in a room, up to the
    earliest reflection of the loudspeaker at that distance, less what the microphones'
    offset from the pan-tilt axes can shorten that path by (at most twice the offset)."""
    from .hrir import SPEED_OF_SOUND

    w = float(rig.binaural_calibration.hrir_window)
    n = len(source_pt)
    if not math.isnan(w):
        return None if w == 0.0 else np.full(n, w)
    room = devices.room if devices is not None else None
    if room is None:
        return None
    e_in_pt = geometry.pt_from_e(0.0, 0.0)
    offset = max(float(np.linalg.norm(e_in_pt.apply(np.asarray(m, float))))
                 for m in (geometry.mic_left, geometry.mic_right))
    extra = np.array([room.first_reflection(source_pt[d]) for d in range(n)])
    return np.maximum(extra - 2.0 * offset, 0.0) / SPEED_OF_SOUND


#: floors of the fitted deviations (s, dB): what the cue extraction can promise across stimuli.
#: A quiet rig's 20 repetitions of the same noise give τ within a microsecond, but a voice's
#: ITD differs from broadband noise's by tens of µs (a diffracting head's ITD depends on
#: frequency; impep.audition's benchmark measures up to 57 µs on speech-like sound), and its
#: ILDs by about a dB; a σ below that would make the sensor model veto the true direction.
#: In a room the ILD's floor is wider: a source between the plan's distances (where the check
#: and the map interpolate) meets each channel's comb of early reflections at another phase,
#: which the cells' repetitions at their own distance never see (benchmarks/diag_localisation.py).
MIN_STD = (25e-6, 2.5)


def build_table(journal: Journal, plan: SweepPlan, samplerate: float, rig,
                min_std: tuple[float, float] = MIN_STD) -> BinauralTable:
    """The statistics of Pinho et al. (CogSys 2008) from the journal (S = 1: the cell's
    measurements; S = 0: every other cell's), deviations floored at ``min_std``; each cell's
    true source direction from the journaled PTU angles."""
    from impep.audition import binaural_cues

    probe = binaural_cues(np.zeros((int(0.05 * samplerate), 2)), samplerate)
    freqs = np.asarray(probe.centre_freqs, float)
    tau, ild, src = journal.cue_arrays(len(freqs))
    meta = {"plan": plan.as_dict(), "samplerate": samplerate, "min_std": list(min_std),
            "source_in_head_mean": np.nanmean(src, axis=3).tolist(),
            "coordinates": "pan = -azimuth, tilt = -elevation (interaural-polar in {E}); "
                           "cell_azimuth/cell_elevation: the true directions in {E}",
            "journal": str(journal.path)}
    return BinauralTable.from_measurements(plan.distances, plan.azimuths, plan.elevations,
                                           freqs, tau, ild, quadrant=True, meta=meta,
                                           min_std=min_std, source=src)


#: where the localisation check puts its test sources (m): between the plan's distances, where
#: a head in a room mostly hears its talkers
CHECK_DISTANCES = (1.0, 2.0)


def localisation_check(devices: FakeRig, plan: SweepPlan, table: BinauralTable,
                       cues: Callable, n: int, seed: int,
                       distances: tuple[float, ...] = CHECK_DISTANCES) -> dict:
    """Fake sources at positions *not* in the plan (between its azimuths and elevations, at
    ``distances`` in turn), in the rig's room, each localised with the table as the DASM;
    errors against the source's true azimuth and elevation in the head frame, per distance."""
    from .binaural_localise import localise, summarise
    from .binaural_plan import source_in_head

    rng = np.random.default_rng([seed, 0x10CA1])
    ptu = devices.ptu
    geometry = devices.world.head.geometry
    az0, az1 = plan.azimuths[0], plan.azimuths[-1]
    el0, el1 = plan.elevations[0], plan.elevations[-1]
    truth, est, est_itd = [], [], []
    for k in range(n):
        d = distances[k % len(distances)]
        th = rng.uniform(az0, az1)
        ph = rng.uniform(el0, el1)
        source = devices.place_source(d)
        ptu.move_to(-th, -ph, wait=True)
        ptu.clock.sleep(plan.settle)
        m = Measurement(-1, 0, 0, 0, k)
        rec = devices.audio.playrec(stimulus(plan, m, seed + 7919, stimulus_level(d)))
        c = cues(rec, devices.audio.samplerate)
        pan, tilt = ptu.position()
        _, th_true, ph_true = source_in_head(geometry, pan, tilt, source)
        truth.append((d, th_true, ph_true))
        est.append(localise(table, float(c.tau), np.asarray(c.ild)))
        est_itd.append(localise(table, float(c.tau), np.asarray(c.ild), use_ild=False))
    rep = summarise(truth, est, est_itd, np.asarray(plan.distances))
    return {**asdict(rep), "markdown": rep.markdown()}

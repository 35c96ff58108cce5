"""SOFA (AES69) HRIR files: the sweep's measured set written, a head's set read.

Written with sofar (the ``sofa`` extra: ``pip install 'impep[sofa]'``), imported only when a
file is written or read. The convention is ``SimpleFreeFieldHRIR`` 1.0:

- ``Data.IR`` (M, 2, N): left, right; time zero at the stimulus's start (``Data.Delay`` 0),
  the flight time from the loudspeaker included; ``Data.SamplingRate`` the rig's.
- ``SourcePosition`` (M, 3) spherical: azimuth counter-clockwise from the front, elevation
  up (degrees), distance (m), from the interaural centre (the listener's origin, the
  microphones' midpoint); ``SourceView`` the loudspeaker's axis (it faces the pan-tilt axes).
- ``ListenerPosition`` [0, 0, 0], ``ListenerView`` [1, 0, 0] (the gaze), ``ListenerUp``
  [0, 0, 1]; ``ReceiverPosition`` the microphones relative to the interaural centre;
  ``EmitterPosition`` the loudspeaker's centre.
- ``MeasurementDistance`` (M,) m: the plan's distance, loudspeaker to the pan-tilt axes.

The convention fixes ``GLOBAL_RoomType`` to "free field"; a sweep measured in a room says
which in ``GLOBAL_RoomDescription`` (its responses then hold the room's reflections that
arrive within their length).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .hrir import HrirSet, sofa_cartesian

CONVENTION = "SimpleFreeFieldHRIR"
EXTRA = "pip install 'impep[sofa]'"


class SofaError(ValueError):
    """A SOFA file that cannot be used (the message names the file and what is allowed)."""


def _sofar(what: str):
    try:
        import sofar
    except ImportError:
        raise SofaError(f"{what} needs sofar: {EXTRA}") from None
    return sofar


@dataclass(frozen=True)
class SofaHead:
    """A head read from a SOFA file: unit directions (M, 3) in SOFA's axes (x front, y
    left, z up) seen from the interaural centre, source distances (M,) m, responses
    (M, 2, N) (left, right) with ``Data.Delay`` applied, at ``samplerate`` Hz."""

    path: str
    samplerate: float
    directions: np.ndarray
    distances: np.ndarray
    irs: np.ndarray

    def check_samplerate(self, samplerate: float) -> None:
        if abs(float(samplerate) - self.samplerate) > 1e-6 * self.samplerate:
            raise SofaError(f"{self.path}: Data.SamplingRate {self.samplerate:g} Hz, the "
                            f"audio runs at {float(samplerate):g} Hz; allowed: a file at "
                            f"the rig's sample rate (audio.samplerate), resample it")


def write_sofa(path: str | Path, hrirs: HrirSet, *, room: str = "free field",
               title: str = "IMPEP head, binaural sweep", comment: str = "") -> Path:
    """Write ``hrirs`` as a ``SimpleFreeFieldHRIR`` file at ``path``, verified by
    ``sofar.verify`` before it is written; ``room``: "free field" or a description of the
    room the sweep was measured in."""
    sofar = _sofar(f"--sofa {path}")
    s = sofar.Sofa(CONVENTION)
    s.GLOBAL_Title = title
    s.GLOBAL_ListenerShortName = "IMPEP"
    s.GLOBAL_DatabaseName = "impep"
    lo, hi = int(hrirs.repetitions.min()), int(hrirs.repetitions.max())
    s.GLOBAL_History = ("impep-calibrate binaural: exponential sine sweeps (Farina, AES 108th "
                        "Convention, 2000), each deconvolved by its regularised inverse filter; "
                        f"each direction the mean of {lo if lo == hi else f'{lo}-{hi}'} "
                        f"repetitions")
    s.GLOBAL_Comment = comment
    s.Data_IR = np.asarray(hrirs.irs, float)
    s.Data_SamplingRate = float(hrirs.samplerate)
    s.Data_Delay = np.zeros((1, 2))
    s.SourcePosition = np.asarray(hrirs.positions, float)
    s.SourceView = np.asarray(hrirs.source_view, float)
    s.SourceUp = np.array([0.0, 0.0, 1.0])
    s.ListenerPosition = np.zeros(3)
    s.ListenerView = np.array([1.0, 0.0, 0.0])
    s.ListenerUp = np.array([0.0, 0.0, 1.0])
    s.ReceiverPosition = np.asarray(hrirs.receivers, float)[:, :, None]
    s.EmitterPosition = np.zeros((1, 3, 1))
    s.add_attribute("GLOBAL_ListenerDescription",
                    "IMPEP robotic head on a PTU-46 pan-tilt unit; the listener's origin is "
                    "the microphones' midpoint, its view the gaze (the head's Z axis)")
    s.add_attribute("GLOBAL_ReceiverDescription",
                    "the Edirol FA-66's two microphones on the head: left, right")
    s.add_attribute("GLOBAL_SourceDescription",
                    "the calibration loudspeaker, fixed in front of the pan-tilt base at each "
                    "session's distance, facing the pan-tilt axes; the head pans and tilts")
    s.add_attribute("GLOBAL_EmitterDescription", "the loudspeaker's single driver")
    s.add_attribute("GLOBAL_RoomDescription", room)
    s.add_variable("MeasurementDistance", np.asarray(hrirs.plan_distance, float), "double",
                   "M")
    s.add_attribute("MeasurementDistance_Units", "metre")
    s.add_attribute("MeasurementDistance_LongName",
                    "the plan's distance, loudspeaker to the pan-tilt axes")
    s.verify()
    path = Path(path)
    sofar.write_sofa(str(path), s)
    return path


def read_sofa_head(path: str | Path) -> SofaHead:
    """A ``SimpleFreeFieldHRIR`` file as a :class:`SofaHead`; :class:`SofaError` naming the
    file and what is allowed when it is missing, not SOFA, of another convention or
    malformed."""
    p = Path(path)
    allowed = f"allowed: a SOFA file of the {CONVENTION} convention"
    if not p.is_file():
        what = "is a directory" if p.is_dir() else "no such file"
        raise SofaError(f"{p}: {what}; {allowed}")
    sofar = _sofar(f"the SOFA head {p}")
    try:
        s = sofar.read_sofa(str(p), verify=False, verbose=False)
    except Exception as exc:                      # netCDF4 and sofar raise many kinds
        raise SofaError(f"{p}: not a readable SOFA file ({type(exc).__name__}: "
                        f"{str(exc)[:80]}); {allowed}") from None
    conv = str(getattr(s, "GLOBAL_SOFAConventions", ""))
    if conv != CONVENTION:
        raise SofaError(f"{p}: a SOFA file of the {conv or 'unnamed'} convention; {allowed}")
    ir = np.asarray(s.Data_IR, float)
    if ir.ndim != 3 or ir.shape[1] != 2 or ir.shape[0] < 1 or ir.shape[2] < 2:
        raise SofaError(f"{p}: Data.IR has shape {ir.shape}; allowed: (M, 2, N), two "
                        f"receivers (left, right)")
    if not np.all(np.isfinite(ir)):
        raise SofaError(f"{p}: Data.IR holds NaN or inf")
    fs = float(np.asarray(s.Data_SamplingRate, float).ravel()[0])
    if not fs > 0:
        raise SofaError(f"{p}: Data.SamplingRate {fs:g}; allowed: > 0 Hz")
    pos = np.atleast_2d(np.asarray(s.SourcePosition, float))
    if pos.shape[0] == 1 and ir.shape[0] > 1:
        raise SofaError(f"{p}: one SourcePosition for {ir.shape[0]} responses; allowed: one "
                        f"per response")
    kind = str(s.SourcePosition_Type)
    xyz = sofa_cartesian(pos) if kind == "spherical" else pos
    if kind not in ("spherical", "cartesian"):
        raise SofaError(f"{p}: SourcePosition_Type {kind!r}; allowed: spherical, cartesian")
    r = np.linalg.norm(xyz, axis=1)
    if not np.all(r > 0):
        raise SofaError(f"{p}: a SourcePosition at the listener's origin; allowed: distance "
                        f"> 0 m")
    delay = np.asarray(s.Data_Delay, float)
    delay = np.broadcast_to(delay.reshape(-1, 2), (ir.shape[0], 2))
    if np.any(delay < 0) or not np.all(np.isfinite(delay)):
        raise SofaError(f"{p}: Data.Delay holds negative or non-finite delays; allowed: >= 0 "
                        f"samples")
    if np.any(delay != 0):
        k = np.round(delay).astype(int)
        out = np.zeros((ir.shape[0], 2, ir.shape[2] + int(k.max())))
        for m in range(ir.shape[0]):
            for e in range(2):
                out[m, e, k[m, e]:k[m, e] + ir.shape[2]] = ir[m, e]
        ir = out
    return SofaHead(str(p), fs, xyz / r[:, None], r, ir)

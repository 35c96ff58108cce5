"""Opening the rig for the live loop, and closing it whatever happens.

``open_rig(rig, fake=True, scenario=...)`` builds one simulated world and opens every fake on
it (so the PTU's moves are seen, heard and felt by the others); otherwise each device is opened
from its URL in the rig file. The stereo calibration comes from ``cameras.calibration`` (what
``impep-calibrate stereo`` wrote) or, on the fake, from the renderer's true rig; the binaural
cue table from ``audio.calibration`` or, on the fake, the table shipped in
``impep/fakes/data/`` (made by ``impep-calibrate binaural`` on the simulated head; see
``fakes/data/README.md``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any


class RigError(Exception):
    """The rig cannot be opened for the live loop; the message says what to fix."""


@dataclass
class OpenRig:
    ptu: Any
    stereo: Any
    audio: Any = None
    imu: Any = None
    stereo_rig: Any = None
    cue_table: Any = None
    world: Any = None
    notes: list[str] = field(default_factory=list)

    def close(self) -> None:
        for dev in (self.stereo, self.audio, self.imu, self.ptu):
            if dev is not None:
                try:
                    dev.close()
                except Exception:
                    pass


def fake_cue_table_path() -> Path:
    return Path(str(resources.files("impep.fakes") / "data" / "binaural_table_fake.npz"))


def load_calibration(rig, *, fake: bool):
    """(stereo rig or None, binaural table or None) from the calibration files ``rig``
    names (the fake's own table when ``fake`` and none is named); :class:`RigError` naming
    the key and the file when one cannot be used. Opens no device."""
    from impep.calibration.binaural_table import BinauralTable, BinauralTableError
    from impep.vision.stereo import CalibrationFileError, StereoRig

    stereo_rig = table = None
    if rig.cameras.calibration:
        try:
            stereo_rig = StereoRig.load(rig.cameras.calibration)
        except CalibrationFileError as exc:
            raise RigError(f"{rig.source}: cameras.calibration: {exc}") from None
    path = Path(rig.audio.calibration) if rig.audio.calibration else \
        (fake_cue_table_path() if fake else None)
    if path is not None:
        try:
            table = BinauralTable.load(path)
        except BinauralTableError as exc:
            raise RigError(f"{rig.source}: audio.calibration: {exc}" if rig.audio.calibration
                           else str(exc)) from None
    return stereo_rig, table


def open_rig(rig, *, fake: bool, scenario: str | None = None, rate: float = 1.0,
             seed: int | None = None) -> OpenRig:
    """Open the devices of ``rig`` (or the simulated rig). ``rate``: the simulated clock's
    speed (1 real time, ``math.inf`` as fast as possible), also a replayed bag's.

    The calibration files are read first (a bad one is refused before any device opens).
    With ``fake`` the rig file's devices are not opened (the simulated rig's are; a note
    says so), and its grid, rates, head geometry and calibration files are used. A simulated
    world in real time is returned held: its clock starts when the live loop releases it."""
    import math

    from impep.drivers import NotSupported, scheme_of
    from impep.drivers.rig_devices import open_from_rig

    fakes = [k for k in ("ptu", "stereo") if scheme_of(getattr(rig.devices, k)) == "fake"]
    if not fake and fakes:
        raise RigError(f"{rig.source}: {' and '.join('devices.' + k for k in fakes)} "
                       f"{'is' if len(fakes) == 1 else 'are'} fake://: run the simulated rig "
                       f"with --fake (one simulated world; the file's grid, rates and "
                       f"calibration are used), or set real ports")
    stereo_rig, table = load_calibration(rig, fake=fake)
    opened = OpenRig(ptu=None, stereo=None, stereo_rig=stereo_rig, cue_table=table)
    try:
        if fake:
            from impep.fakes.sim.world import ScenarioError, World
            real = {k: getattr(rig.devices, k) for k in ("ptu", "stereo", "audio", "imu")
                    if scheme_of(getattr(rig.devices, k)) != "fake"}
            if real:
                opened.notes.append(
                    f"--fake: the simulated rig's devices are used; {rig.source}'s "
                    + ", ".join(f"devices.{k} = {v!r}" for k, v in real.items())
                    + " not opened")
            try:
                world = World.from_scenario(scenario or rig.devices.scenario, rate=rate,
                                            geometry=rig.head_geometry(), seed=seed,
                                            held=not math.isinf(rate))
            except ScenarioError as exc:
                raise RigError(str(exc)) from None
            opened.world = world
            # the loop drives the simulated clock, not the cameras
            extra = {"stereo": {"advance_clock": False}}
            for kind in ("ptu", "stereo", "audio", "imu"):
                setattr(opened, kind, open_from_rig(rig, kind, url="fake://", world=world,
                                                    **extra.get(kind, {})))
            if opened.stereo_rig is None:
                opened.stereo_rig = opened.stereo.true_rig()
        else:
            from impep.drivers.bag import replay_options
            # bag:// devices share one clock; the loop's steps never read the inertial
            # estimate (it is logged), so the IMU's stream need not hold that clock; the
            # audio is read a step ahead, its cues computed while the step runs
            replay = replay_options(rig, rate, loose=("imu",),
                                    lead={"audio": 1.0 / float(rig.runtime.rate_hz)})
            for kind in ("ptu", "stereo", "audio", "imu"):
                setattr(opened, kind, open_from_rig(rig, kind, **replay.get(kind, {})))
            if opened.stereo_rig is None:
                try:   # a served simulated pair knows its own rig; real cameras do not
                    opened.stereo_rig = opened.stereo.true_rig()
                except NotSupported:
                    raise RigError(f"{rig.source}: cameras.calibration is empty: run "
                                   f"impep-calibrate stereo and give the stereo.yaml it "
                                   f"wrote") from None
                opened.notes.append("cameras.calibration is empty: using the simulated "
                                    "cameras' own rig")
            if opened.cue_table is None:
                opened.notes.append("no binaural table (audio.calibration): audition off")
        if opened.stereo_rig.matcher != rig.cameras.matcher:
            opened.stereo_rig = opened.stereo_rig.with_settings(matcher=rig.cameras.matcher)
        return opened
    except BaseException:
        opened.close()
        raise

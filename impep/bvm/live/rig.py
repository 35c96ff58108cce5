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


def open_rig(rig, *, fake: bool, scenario: str | None = None, rate: float = 1.0,
             seed: int | None = None) -> OpenRig:
    """Open the devices of ``rig`` (or the simulated rig). ``rate``: the simulated clock's
    speed (1 real time, ``math.inf`` as fast as possible), also a replayed bag's."""
    from impep.calibration.binaural_table import BinauralTable, BinauralTableError
    from impep.drivers import NotSupported, scheme_of
    from impep.drivers.rig_devices import open_from_rig

    opened = OpenRig(ptu=None, stereo=None)
    try:
        if fake:
            from impep.fakes.sim.world import World
            world = World.from_scenario(scenario or rig.devices.scenario, rate=rate,
                                        geometry=rig.head_geometry(), seed=seed)
            opened.world = world
            # the loop drives the simulated clock, not the cameras
            extra = {"stereo": {"advance_clock": False}}
            for kind in ("ptu", "stereo", "audio", "imu"):
                setattr(opened, kind, open_from_rig(rig, kind, url="fake://", world=world,
                                                    **extra.get(kind, {})))
            opened.stereo_rig = opened.stereo.true_rig()
            table_path = Path(rig.audio.calibration) if rig.audio.calibration else \
                fake_cue_table_path()
        else:
            if any(scheme_of(u) == "fake" for u in (rig.devices.ptu, rig.devices.stereo)):
                raise RigError(f"{rig.source}: the live loop on fake devices is --fake (one "
                               f"simulated world); set devices.* to real ports for a real run")
            from impep.drivers.bag import replay_options
            replay = replay_options(rig, rate)      # bag:// devices share one clock
            for kind in ("ptu", "stereo", "audio", "imu"):
                setattr(opened, kind, open_from_rig(rig, kind, **replay.get(kind, {})))
            if rig.cameras.calibration:
                from impep.vision import StereoRig
                opened.stereo_rig = StereoRig.load(rig.cameras.calibration)
            else:
                try:   # a served simulated pair knows its own rig; real cameras do not
                    opened.stereo_rig = opened.stereo.true_rig()
                except NotSupported:
                    raise RigError(f"{rig.source}: cameras.calibration is empty: run "
                                   f"impep-calibrate stereo and give the stereo.yaml it "
                                   f"wrote") from None
                opened.notes.append("cameras.calibration is empty: using the simulated "
                                    "cameras' own rig")
            table_path = Path(rig.audio.calibration) if rig.audio.calibration else None
            if table_path is None:
                opened.notes.append("no binaural table (audio.calibration): audition off")
        if table_path is not None:
            try:
                opened.cue_table = BinauralTable.load(table_path)
            except BinauralTableError as exc:
                raise RigError(str(exc)) from None
        return opened
    except BaseException:
        opened.close()
        raise


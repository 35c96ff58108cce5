"""Replay of a recorded stereo stream, and the recorder that writes one.

The format: ``DIR/left_000123.png``, ``DIR/right_000123.png`` and ``DIR/timestamps.csv``
(``index,t_left,t_right``).
"""

from __future__ import annotations

import csv
import logging
import os
import re
from pathlib import Path
from typing import Any


from impep.clock import Clock

from impep.drivers.errors import (DeviceNotFound, DeviceTimeout,
                                  ProtocolError)
from impep.drivers.interfaces import StereoCamera

log = logging.getLogger("impep.drivers.stereo")

from .pairing import FrameSource, PairedStereo, RawFrame

_NAME = re.compile(r"^(left|right)_(\d+)\.(png|pgm|tif|tiff|bmp)$")


class ReplaySource(FrameSource):
    """One side of a recording: its files in index order with their time stamps."""

    def __init__(self, name: str, files: list[tuple[float, int, Path]]) -> None:
        self.name = name
        self._files = files
        self._pos = 0

    def next(self, timeout: float) -> RawFrame:
        import cv2
        if self._pos >= len(self._files):
            raise DeviceTimeout(f"the recording has no more {self.name} frames",
                                device="stereo", port=self.name, hint="end of the replay")
        t, idx, path = self._files[self._pos]
        self._pos += 1
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise ProtocolError(f"{path} is not a readable image", device="stereo",
                                port=self.name)
        return RawFrame(t, img, idx)

    def info(self) -> dict[str, Any]:
        return {"frames": len(self._files), "position": self._pos}


def open_replay(url: str, *, fps: float = 15.0, pair_tolerance: float = 0.005,
                bayer: str | None = None, clock: Clock | None = None,
                timeout: float = 2.0, max_outage: float | None = None,
                max_retry: float | None = None) -> PairedStereo:
    """Open ``replay://DIR``: the pairs recorded there, as fast as they are grabbed.

    Time stamps come from DIR/timestamps.csv (``index,t_left,t_right``, s); without it frame
    ``i`` is at ``i / fps``. A file missing on one side leaves its partner unpaired (and
    dropped, counted). The end of the recording is a :class:`DeviceTimeout`.
    """
    folder = Path(url.split("://", 1)[1])
    if not folder.is_dir():
        raise DeviceNotFound(f"no recording directory {folder}", device="stereo", port=url,
                             hint="record one with impep.drivers.stereo.record()")
    found: dict[str, dict[int, Path]] = {"left": {}, "right": {}}
    for p in folder.iterdir():
        m = _NAME.match(p.name)
        if m:
            found[m.group(1)][int(m.group(2))] = p
    if not found["left"] or not found["right"]:
        raise DeviceNotFound(f"{folder} holds no left_NNNNNN.png / right_NNNNNN.png pairs",
                             device="stereo", port=url, hint="is it a recording directory?")
    stamps: dict[int, tuple[float, float]] = {}
    ts_file = folder / "timestamps.csv"
    if ts_file.exists():
        with ts_file.open() as fh:
            for row in csv.DictReader(fh):
                try:
                    stamps[int(row["index"])] = (float(row["t_left"]), float(row["t_right"]))
                except (KeyError, ValueError):
                    raise ProtocolError(f"{ts_file}: rows must be index,t_left,t_right "
                                        f"numbers, got {row}", device="stereo",
                                        port=url) from None
    sides = []
    for k, side in enumerate(("left", "right")):
        files = []
        for idx, path in sorted(found[side].items()):
            t = stamps[idx][k] if idx in stamps else idx / fps
            files.append((t, idx, path))
        sides.append(ReplaySource(f"{side} of {folder}", files))
    return PairedStereo(sides[0], sides[1], port=url, pair_tolerance=pair_tolerance,
                        bayer=bayer, clock=clock, timeout=timeout, max_outage=max_outage,
                        max_retry=max_retry,
                        fps=fps, details={"backend": "replay", "directory": str(folder),
                                 "pairs": min(len(found["left"]), len(found["right"]))})


def record(camera: StereoCamera, directory: str | os.PathLike, n_frames: int,
           timeout: float | None = None) -> Path:
    """Grab ``n_frames`` pairs from ``camera`` into ``directory`` in the replay format."""
    import cv2
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for _ in range(int(n_frames)):
        f = camera.grab(timeout)
        for side, img in (("left", f.left), ("right", f.right)):
            if not cv2.imwrite(str(out / f"{side}_{f.index:06d}.png"), img):
                raise OSError(f"cannot write {out / f'{side}_{f.index:06d}.png'}")
        rows.append((f.index, f.t, f.t))
    with (out / "timestamps.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["index", "t_left", "t_right"])
        w.writerows(rows)
    return out

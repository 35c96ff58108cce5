"""Map snapshots (``--out DIR``) and pictures like Fig. 16 of Ferreira et al. 2011.

Snapshot format (``map_*.npz``, ``numpy.savez``, no pickles; version 1):

===============  ==================  ==========================================================
name             shape / type        meaning
===============  ==================  ==========================================================
header           0-d unicode         JSON: {"format": "impep-bvm-snapshot", "version": 1,
                                     "t": s, "pan": rad, "tilt": rad (the map frame's
                                     orientation in {PT}: it turns with the pan and is
                                     stabilised in tilt, so tilt is 0), "gaze_tilt": rad
                                     (where the head looked), "grid": {n, rho_min,
                                     rho_max, dtheta, dphi, theta_min, theta_max, phi_min,
                                     phi_max} (m, rad)}
occupancy        (n, nθ, nφ) float16  P(O = 1) per cell, egocentric ({E} at time t)
===============  ==================  ==========================================================
"""

from __future__ import annotations

import errno
import json
import math
import os
from pathlib import Path
from typing import Any, Callable, IO

import numpy as np

from impep.geometry import head_rotation

FORMAT = "impep-bvm-snapshot"
VERSION = 1


class OutputError(OSError):
    """A result that could not be written; the message is the one line to show (a full disk
    says so and what to do)."""

    @classmethod
    def of(cls, exc: OSError, path: Path | str) -> "OutputError":
        if exc.errno in (errno.ENOSPC, errno.EDQUOT):
            return cls(exc.errno, f"no space left on {path}: free space or choose another "
                                  f"--out")
        return cls(exc.errno, f"cannot write {path}: {exc.strerror or exc}")

    def __str__(self) -> str:
        return str(self.strerror)


def write_atomic(path: Path, write: Callable[[IO[bytes]], None]) -> Path:
    """``write(file)`` to a temporary file beside ``path``, then rename it over ``path``: a
    reader, a kill or a full disk sees the old file or the new one, never half of one. A
    failed write leaves no temporary file and raises :class:`OutputError`."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    try:
        with open(tmp, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except OSError as exc:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise OutputError.of(exc, path) from None
    return path


def write_json(path: Path, doc: Any) -> Path:
    """``doc`` as indented JSON to ``path``, atomically (:func:`write_atomic`)."""
    data = json.dumps(doc, indent=2).encode()
    return write_atomic(path, lambda fh: fh.write(data))


def save_snapshot(path: Path, occ: np.ndarray, grid, t: float, pan: float, tilt: float,
                  gaze_tilt: float | None = None) -> Path:
    """Write a snapshot (the module's format) atomically; ``t`` in seconds since the run's
    start."""
    g = {k: float(getattr(grid, k)) for k in ("rho_min", "rho_max", "dtheta", "dphi",
                                                "theta_min", "theta_max", "phi_min", "phi_max")}
    g["n"] = int(grid.n)
    head = {"format": FORMAT, "version": VERSION, "t": float(t), "pan": float(pan),
            "tilt": float(tilt), "gaze_tilt": float(tilt if gaze_tilt is None else gaze_tilt),
            "grid": g}
    occ16 = occ.astype(np.float16)
    return write_atomic(path, lambda fh: np.savez_compressed(
        fh, header=np.array(json.dumps(head)), occupancy=occ16))


class SnapshotError(ValueError):
    """A snapshot file that cannot be read; the message names it and says why."""


def load_snapshot(path: Path) -> tuple[dict, np.ndarray]:
    """(header, occupancy (n, nθ, nφ) float32) of a snapshot; :class:`SnapshotError` naming
    the file when it is not one (missing, truncated, another file, another format)."""
    import zipfile

    try:
        with np.load(path, allow_pickle=False) as z:
            if not hasattr(z, "files") or not {"header", "occupancy"} <= set(z.files):
                raise SnapshotError(f"{path}: not an impep BVM snapshot (an .npz with header "
                                    f"and occupancy)")
            head = json.loads(str(z["header"]))
            occ = z["occupancy"].astype(np.float32)
    except SnapshotError:
        raise
    except FileNotFoundError:
        raise SnapshotError(f"{path}: no such snapshot") from None
    except OSError as exc:
        raise SnapshotError(f"{path}: cannot read the snapshot: {exc.strerror or exc}") from None
    except (ValueError, EOFError, KeyError, zipfile.BadZipFile, AttributeError) as exc:
        raise SnapshotError(f"{path}: not a readable impep BVM snapshot (truncated or another "
                            f"file: {type(exc).__name__})") from None
    if not isinstance(head, dict) or head.get("format") != FORMAT:
        raise SnapshotError(f"{path}: not an impep BVM snapshot (header format "
                            f"{head.get('format') if isinstance(head, dict) else head!r})")
    if head.get("version") != VERSION or occ.ndim != 3:
        raise SnapshotError(f"{path}: snapshot version {head.get('version')} with a "
                            f"{occ.ndim}-d map; this impep reads version {VERSION}, 3-d")
    return head, occ


def _neck_points(occ: np.ndarray, grid, threshold: float, pan: float, tilt: float):
    """(points (m, {PT}), P(O = 1)) of the cells above ``threshold``."""
    mask = occ > threshold
    pts = grid.to_cartesian()[mask] @ head_rotation(pan, tilt).T
    return pts, occ[mask]


_VIEWS = ((0, 1, "X (left)", "Y (up)", "frontal view"),
          (0, 2, "X (left)", "Z (forward)", "top view"))


def _draw_view(ax, view, pts, p, grid, threshold, gaze, objects=(), labels=True) -> None:
    """One view (frontal or top) of the cells ``pts`` (opacity growing with P(O = 1)), the
    gaze arrow and each object's id at its centre."""
    a, b, la, lb, name = view
    lim = grid.rho_max * 1.05
    if len(p):
        alpha = np.clip((p - threshold) / max(1 - threshold, 1e-6), 0.15, 1.0)
        ax.scatter(-pts[:, a], pts[:, b], s=4, c=p, cmap="viridis", vmin=threshold,
                   vmax=1.0, alpha=alpha, linewidths=0)
    ax.annotate("", xy=(-gaze[a], gaze[b]), xytext=(0, 0),
                arrowprops=dict(arrowstyle="->", color="tab:blue", lw=2))
    ax.plot([0], [0], "k^", ms=8)
    for o in objects:
        az, el = math.radians(o["azimuth_deg"]), math.radians(o["elevation_deg"])
        d = o["distance_m"]
        c = d * np.array([math.sin(az) * math.cos(el), math.sin(el), math.cos(az) * math.cos(el)])
        ax.annotate(f"#{o['id']}" if "id" in o else "", xy=(-c[a], c[b]), color="tab:red",
                    fontsize=9, ha="center", va="bottom", xytext=(0, 6),
                    textcoords="offset points")
        ax.plot([-c[a]], [c[b]], "+", color="tab:red", ms=8)
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim if b == 1 else -0.2, lim)
    ax.set_aspect("equal")
    if labels:
        ax.set_xlabel(f"{la} (m, drawn mirrored: the head's left on the left)")
        ax.set_ylabel(f"{lb} (m)")
    ax.set_title(name)
    ax.grid(alpha=0.3)


def save_picture(path: Path, occ: np.ndarray, grid, threshold: float, pan: float,
                 tilt: float, title: str = "", gaze_tilt: float | None = None,
                 objects: list[dict] = ()) -> Path:
    """Cells above ``threshold`` projected to a frontal view (X–Y, seen from behind the head,
    so the head's left is on the left) and a top view (X–Z), in the neck frame {PT}, opacity
    growing with P(O = 1); the gaze drawn as an arrow; ``objects`` (summary entries: id,
    azimuth_deg, elevation_deg, distance_m) marked at their centres."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts, p = _neck_points(occ, grid, threshold, pan, tilt)
    gaze_tilt = tilt if gaze_tilt is None else gaze_tilt
    gaze = head_rotation(pan, gaze_tilt) @ np.array([0.0, 0.0, 1.0]) * grid.rho_max
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.6))
    for ax, view in zip(axes, _VIEWS):
        _draw_view(ax, view, pts, p, grid, threshold, gaze, objects)
    held = f", {len(objects)} objects" if objects else ""
    fig.suptitle(f"BVM cells with P(O=1) > {threshold:g}  {title}{held}  gaze pan "
                 f"{math.degrees(pan):.1f}°, tilt {math.degrees(gaze_tilt):.1f}°")
    fig.tight_layout()
    try:
        return write_atomic(path, lambda fh: fig.savefig(fh, dpi=80, format="png"))
    finally:
        plt.close(fig)


def _snapshot_time(path: Path) -> float:
    """A snapshot's clock time (s), from its header."""
    return round(float(load_snapshot(path)[0]["t"]), 2)


#: the strip shows at most this many instants
STRIP_INSTANTS = 6


def save_strip(path: Path, snapshots: list[Path], grid, threshold: float,
               instants: int = STRIP_INSTANTS) -> Path:
    """Frontal (top row) and top (bottom row) views of the map at up to ``instants`` of the
    snapshot files ``snapshots`` (evenly spread over them, the last always in), side by side
    like Fig. 16 of Ferreira et al. 2011: what the map holds as the run goes on."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not snapshots:
        raise ValueError("no snapshots to draw a strip from")
    by_time = {}                 # the final map repeats the last periodic snapshot's time
    for p in snapshots:
        by_time[_snapshot_time(p)] = p
    snapshots = [by_time[t] for t in sorted(by_time)]
    k = min(instants, len(snapshots))
    pick = sorted({int(round(x)) for x in np.linspace(0, len(snapshots) - 1, k)})
    fig, axes = plt.subplots(2, len(pick), figsize=(2.8 * len(pick), 5.6), squeeze=False)
    for col, idx in enumerate(pick):
        head, occ = load_snapshot(snapshots[idx])
        pts, p = _neck_points(occ, grid, threshold, head["pan"], head["tilt"])
        gaze = head_rotation(head["pan"], head["gaze_tilt"]) @ np.array([0.0, 0.0, 1.0]) \
            * grid.rho_max
        for row, view in enumerate(_VIEWS):
            ax = axes[row, col]
            _draw_view(ax, view, pts, p, grid, threshold, gaze, labels=False)
            ax.set_title(f"t = {head['t']:.1f} s, {view[4]}", fontsize=9)
            ax.tick_params(labelsize=7)
    fig.suptitle(f"BVM cells with P(O=1) > {threshold:g} over the run (neck frame; "
                 f"frontal: X left–Y up, top: X left–Z forward, m; the gaze in blue)",
                 fontsize=10)
    fig.tight_layout()
    try:
        return write_atomic(path, lambda fh: fig.savefig(fh, dpi=80, format="png"))
    finally:
        plt.close(fig)

"""Objects in the map: clusters of occupied cells, and the run's objects, each reported once.

A search (:func:`find_objects`) labels the cells above the report threshold into 26-connected
clusters (θ wrapping) and describes each in the neck frame {PT}. The :class:`ObjectTracker`
keeps one :class:`ObjectTrack` per physical object over the run: a cluster belongs to the
track whose cells it overlaps (compared in the neck frame, where a static object's cells stay
put whatever the gaze, grown by :data:`MATCH_GROW` cells to absorb the map's sub-cell pan
remainder); several clusters overlapping one track are one object seen in parts (their union
is the object); a cluster overlapping several tracks joins them (the older id stays). A
cluster that overlaps nothing matches a track by its centre, moved by the track's velocity
from where it was last seen (a moving object may leave its old cells between searches);
otherwise it is a new object. A moving track continues with the cluster at its predicted
position, and what its old cells still hold gets no id (:meth:`ObjectTracker.
_follow_movers`); a moving track whose motion run back in time passes where an older track
was seen continues that one (:meth:`ObjectTracker._stitch`: the gaze left it and found it
again). So an object keeps its id through silences, gaze shifts and partial views as long as
the map remembers it, and a moving one while the gaze comes back to it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from impep.geometry import head_rotation

#: clusters smaller than this are speckle, not objects (40 cells of 1° × 2° at one distance
#: cell: a patch of about 8 × 14 cm at 1 m, 17 × 31 cm at 2.2 m; the map remembers, so the
#: stereo's stray cells gather into small clusters that a forgetting map had dropped)
MIN_OBJECT_CELLS = 40
#: a track's cells are grown by this many cells (θ and φ) before the overlap test
MATCH_GROW = 2
#: a cluster overlapping no track still continues one whose predicted centre is this close
MATCH_ANGLE_DEG = 8.0
MATCH_LOG_DISTANCE = 0.3
#: a moving track run back in time continues an older one that was seen within this
#: distance of its path (m), grown by this share of its speed times the time run back (the
#: velocity's error)
STITCH_M = 0.25
STITCH_SPEED_ERROR = 0.3
#: the velocity is fitted over the track's centres of the last VELOCITY_WINDOW_S seconds in
#: view and reported when the object moved farther than MOVING_M over at least MOVING_MIN_S
VELOCITY_WINDOW_S = 6.0
MOVING_M = 0.15
MOVING_MIN_S = 1.0
#: an object is "heard" when the auditory evidence its cells drew exceeds this (nats, summed
#: log-odds over the object's cells)
HEARD_NATS = 1.0


@dataclass(eq=False)
class FoundObject:
    """One cluster of the map now, in the neck frame {PT} (positive azimuth left)."""

    azimuth_deg: float
    elevation_deg: float
    distance_m: float
    p_max: float
    cells: int
    extent: dict = field(default_factory=dict)     # [lo, hi] per axis (deg, deg, m)
    mask: np.ndarray | None = field(default=None, repr=False)   # (n, nθ, nφ) in the map frame

    def as_dict(self) -> dict:
        return {"azimuth_deg": self.azimuth_deg, "elevation_deg": self.elevation_deg,
                "distance_m": self.distance_m, "p_max": self.p_max, "cells": self.cells,
                "extent": self.extent}

    @property
    def position(self) -> np.ndarray:
        """The centre as a point (m) in {PT}."""
        return _point(self.azimuth_deg, self.elevation_deg, self.distance_m)


def _point(az_deg: float, el_deg: float, d: float) -> np.ndarray:
    a, e = math.radians(az_deg), math.radians(el_deg)
    return d * np.array([math.sin(a) * math.cos(e), math.sin(e), math.cos(a) * math.cos(e)])


def find_objects(occ: np.ndarray, grid, threshold: float, pan: float, tilt: float,
                 min_cells: int = MIN_OBJECT_CELLS, masks: bool = False) -> list[FoundObject]:
    """Clusters of at least ``min_cells`` cells with P(O=1) > threshold (26-connected, θ
    wrapping), reported in the neck frame {PT} with the map's frame at (pan, tilt): centre
    (occupancy-weighted direction, geometric mean distance), extent, largest P(O = 1) and
    size; with ``masks`` each cluster's cells too (map frame)."""
    from scipy import ndimage

    mask = occ > threshold
    if not mask.any():
        return []
    labels, n = ndimage.label(mask, structure=np.ones((3, 3, 3)))
    if grid.wraps_theta and n > 1:   # merge clusters that meet across θ = ±π
        a, b = labels[:, 0, :], labels[:, -1, :]
        both = (a > 0) & (b > 0)
        for la, lb in set(zip(a[both].tolist(), b[both].tolist())):
            if la != lb:
                labels[labels == lb] = la
    rho, th, ph = grid.centres()
    R = head_rotation(pan, tilt)
    out = []
    objects = ndimage.find_objects(labels)
    for lab, box in enumerate(objects, start=1):
        if box is None:
            continue
        sub = labels[box] == lab
        count = int(sub.sum())
        if count < min_cells:
            continue
        sel = np.zeros_like(mask)
        sel[box] = sub
        out.append(describe(occ, sel, rho, th, ph, R, mask=sel if masks else None))
    out.sort(key=lambda o: -o.cells)
    return out


def describe(occ, sel, rho, th, ph, R, mask=None) -> FoundObject:
    """The :class:`FoundObject` of the cells ``sel`` of ``occ`` (grid centres ``rho``,
    ``th``, ``ph``; ``R`` the map frame's orientation in {PT})."""
    w = occ[sel].astype(float)
    c = np.cos(ph[sel])
    d = np.stack([c * np.sin(th[sel]), np.sin(ph[sel]), c * np.cos(th[sel])], -1) @ R.T
    mean_dir = (w[:, None] * d).sum(0)
    mean_dir /= np.linalg.norm(mean_dir)
    az0 = math.atan2(mean_dir[0], mean_dir[2])
    az = np.degrees((np.arctan2(d[:, 0], d[:, 2]) - az0 + math.pi) % (2 * math.pi) - math.pi)
    el = np.degrees(np.arcsin(np.clip(d[:, 1], -1, 1)))
    r = rho[sel]
    az0d = math.degrees(az0)
    extent = {"azimuth_deg": [round(az0d + float(az.min()), 2), round(az0d + float(az.max()), 2)],
              "elevation_deg": [round(float(el.min()), 2), round(float(el.max()), 2)],
              "distance_m": [round(float(r.min()), 3), round(float(r.max()), 3)]}
    return FoundObject(
        azimuth_deg=round(az0d, 2),
        elevation_deg=round(math.degrees(math.asin(np.clip(mean_dir[1], -1, 1))), 2),
        distance_m=round(float(np.exp((w * np.log(r)).sum() / w.sum())), 3),
        p_max=round(float(occ[sel].max()), 4), cells=int(sel.sum()), extent=extent, mask=mask)


@dataclass(eq=False)           # identity: a track is one physical object
class ObjectTrack:
    """One physical object over the run (neck frame {PT}).

    ``looks``: how many times the gaze came to it (it entered the cameras' view; its finding
    is the first);
    ``in_view_s``: how long it was in view; ``last_seen_s``: the last search at which it was
    in view; ``heard_nats``: the auditory evidence its cells drew (summed log-odds, largest
    over the run); ``velocity_m_s`` (x left, y up, z forward) when it moves, else None."""

    id: int
    azimuth_deg: float
    elevation_deg: float
    distance_m: float
    p_max: float
    cells: int
    extent: dict
    first_seen_s: float
    last_seen_s: float
    last_in_map_s: float
    looks: int = 0
    in_view_s: float = 0.0
    heard_nats: float = 0.0
    velocity_m_s: list | None = None
    speed_m_s: float | None = None
    present: bool = True
    in_view: bool = False
    mask: np.ndarray | None = field(default=None, repr=False)   # neck frame, grown
    # (t, x, y, z, in view, az lo, az hi, el lo, el hi, distance lo, hi)
    history: list = field(default_factory=list, repr=False)

    @property
    def heard(self) -> bool:
        return self.heard_nats > HEARD_NATS

    def set(self, o: FoundObject) -> None:
        for k in ("azimuth_deg", "elevation_deg", "distance_m", "p_max", "cells", "extent"):
            setattr(self, k, getattr(o, k))

    def predicted(self, t: float) -> np.ndarray:
        """Where its centre should be at ``t`` (m, {PT}): when it moves, from where it was
        last seen (out of view the map's cells are memory, not a measurement) at its
        velocity."""
        if self.velocity_m_s is not None:
            seen = [r for r in self.history if r[4]]
            if seen:
                t0, *p0 = seen[-1][:4]
                return np.asarray(p0) + np.asarray(self.velocity_m_s) * (t - t0)
        return _point(self.azimuth_deg, self.elevation_deg, self.distance_m)

    @property
    def moving(self) -> bool:
        return self.velocity_m_s is not None

    def fit_velocity(self) -> None:
        """Least-squares velocity over the centres of the last VELOCITY_WINDOW_S seconds it was
        in view (out of view the map holds it where it was last seen moving: its centre there
        is memory, not a measurement); an estimate stays until the next one."""
        h = [r[:4] for r in self.history if r[4]]
        if not h:
            return
        t_end = h[-1][0]
        h = np.array([r for r in h if r[0] >= t_end - VELOCITY_WINDOW_S])
        if len(h) < 3 or h[-1, 0] - h[0, 0] < MOVING_MIN_S:
            return
        self.velocity_m_s = self.speed_m_s = None
        t = h[:, 0] - h[:, 0].mean()
        v = (t[:, None] * (h[:, 1:] - h[:, 1:].mean(0))).sum(0) / (t * t).sum()
        span = h[-1, 0] - h[0, 0]
        if np.linalg.norm(v) * span > MOVING_M and self._extent_shifts(h[0, 0], span):
            self.velocity_m_s = [round(float(x), 3) for x in v]
            self.speed_m_s = round(float(np.linalg.norm(v)), 3)

    def _extent_shifts(self, t0: float, span: float) -> bool:
        """Whether its extent moved as a whole since ``t0`` (both bounds of azimuth,
        elevation or distance the same way, each by more than MOVING_M / 2 over ``span``,
        least squares): a static object the gaze keeps uncovering (a tall speaker seen at
        several tilts) moves its centre too, but only one bound at a time, since the map
        keeps what it saw."""
        h = [r for r in self.history if r[4] and r[0] >= t0 and len(r) > 5]
        if len(h) < 3:
            return True
        t = np.array([r[0] for r in h])
        t -= t.mean()
        bounds = np.array([r[5:11] for r in h])             # az, el (deg), distance (m)
        slopes = (t[:, None] * (bounds - bounds.mean(0))).sum(0) / (t * t).sum()
        d = float(np.mean([np.linalg.norm(r[1:4]) for r in h]))
        scale = (math.radians(1.0) * d,) * 4 + (1.0, 1.0)    # deg → m at its distance
        half = 0.5 * MOVING_M
        for lo, hi in ((0, 1), (2, 3), (4, 5)):
            a, b = slopes[lo] * scale[lo] * span, slopes[hi] * scale[hi] * span
            if a * b > 0 and min(abs(a), abs(b)) > half:
                return True
        return False

    def as_dict(self) -> dict:
        return {"id": self.id, "azimuth_deg": self.azimuth_deg,
                "elevation_deg": self.elevation_deg, "distance_m": self.distance_m,
                "p_max": self.p_max, "cells": self.cells, "extent": self.extent,
                "first_seen_s": self.first_seen_s, "last_seen_s": self.last_seen_s,
                "last_in_map_s": self.last_in_map_s, "looks": self.looks,
                "in_view_s": round(self.in_view_s, 3), "heard": self.heard,
                "heard_nats": round(self.heard_nats, 3), "velocity_m_s": self.velocity_m_s,
                "speed_m_s": self.speed_m_s}


class ObjectTracker:
    """The run's objects, each once, from periodic searches of the map.

    Parameters
    ----------
    grid : :class:`impep.bvm.Grid`
    threshold : float
        P(O = 1) above which a cell is reported.
    view_half : (float, float)
        The cameras' half field of view (horizontal, vertical), rad: an object whose centre
        is within it around the gaze is in view.
    """

    def __init__(self, grid, threshold: float, view_half: tuple[float, float],
                 min_cells: int = MIN_OBJECT_CELLS) -> None:
        self.grid = grid
        self.threshold = float(threshold)
        self.view_half = (float(view_half[0]), float(view_half[1]))
        self.min_cells = int(min_cells)
        self.tracks: list[ObjectTrack] = []
        self._next_id = 1
        self._heard = np.zeros(grid.shape, np.float32)   # neck frame, nats
        self._last_t: float | None = None
        # imported now, before a run's clock starts: the first search would pay for it
        from scipy import ndimage
        ndimage.label(np.zeros((3, 3, 3), bool), structure=np.ones((3, 3, 3)))

    # ---------------------------------------------------------------------- frames
    def _pan_cells(self, pan: float) -> int:
        return int(round(pan / self.grid.dtheta))

    def to_neck(self, a: np.ndarray, pan: float) -> np.ndarray:
        """A map-frame grid array in the neck frame (the map turns with the pan): rolled by
        the pan's whole cells on a full turn of azimuth, shifted (zeros entering) else."""
        s = self._pan_cells(pan)
        if self.grid.wraps_theta:
            return np.roll(a, s, axis=1)
        out = np.zeros_like(a)
        n = a.shape[1]
        if abs(s) < n:
            if s >= 0:
                out[:, s:] = a[:, :n - s]
            else:
                out[:, :n + s] = a[:, -s:]
        return out

    def hear(self, gain: np.ndarray, pan: float) -> None:
        """Add the auditory evidence a step gave, per cell (log-odds, nats, map frame)."""
        self._heard += self.to_neck(np.maximum(gain, 0.0).astype(np.float32), pan)

    def _grow(self, m: np.ndarray) -> np.ndarray:
        """``m`` grown by MATCH_GROW cells in θ and φ (a square) and one in ρ: shifted ORs,
        a few ms on the default grid where a footprint filter took a hundred."""
        def shifted(a, s, axis, wrap):
            if wrap:
                return np.roll(a, s, axis=axis)
            out = np.zeros_like(a)
            src = [slice(None)] * 3
            dst = [slice(None)] * 3
            src[axis] = slice(0, a.shape[axis] - s) if s > 0 else slice(-s, None)
            dst[axis] = slice(s, None) if s > 0 else slice(0, a.shape[axis] + s)
            out[tuple(dst)] = a[tuple(src)]
            return out

        a = m.copy()
        for s in range(1, MATCH_GROW + 1):
            a |= shifted(m, s, 1, self.grid.wraps_theta) | shifted(m, -s, 1,
                                                                   self.grid.wraps_theta)
        b = a.copy()
        for s in range(1, MATCH_GROW + 1):
            b |= shifted(a, s, 2, False) | shifted(a, -s, 2, False)
        return b | shifted(m, 1, 0, False) | shifted(m, -1, 0, False)

    def _in_view(self, o: FoundObject | ObjectTrack, pan: float, tilt: float) -> bool:
        d_az = abs((math.radians(o.azimuth_deg) - pan + math.pi) % (2 * math.pi) - math.pi)
        d_el = abs(math.radians(o.elevation_deg) - tilt)
        return d_az <= self.view_half[0] and d_el <= self.view_half[1]

    # ---------------------------------------------------------------------- a search
    def update(self, t: float, occ: np.ndarray, pan: float, gaze_tilt: float = 0.0
               ) -> list[ObjectTrack]:
        """Search the map now (``occ`` in the map frame, which is at ``pan``, untilted) and
        merge what is found into the tracks; the head looks at (pan, ``gaze_tilt``). Returns
        the tracks present in the map now."""
        dt = 0.0 if self._last_t is None else max(0.0, t - self._last_t)
        self._last_t = t
        found = find_objects(occ, self.grid, self.threshold, pan, 0.0, self.min_cells,
                             masks=True)
        neck = [self.to_neck(o.mask, pan) for o in found]
        # each cluster's best overlapping track; the others it overlaps join that one
        owner: list[ObjectTrack | None] = []
        for m in neck:
            hits = [(int(np.count_nonzero(tr.mask & m)), tr) for tr in self.tracks
                    if tr.mask is not None]
            hits = [h for h in hits if h[0] > 0]
            if not hits:
                owner.append(None)
                continue
            hits.sort(key=lambda h: (-h[0], h[1].id))
            keep = min((h[1] for h in hits), key=lambda tr: tr.id)
            for _, other in hits:
                if other is not keep:
                    self._join(keep, other)
            owner.append(keep)
        owner = [self._alive(o) for o in owner]
        residue = self._follow_movers(found, owner, t)
        for idx, o in enumerate(found):
            if owner[idx] is None and idx not in residue:
                owner[idx] = self._by_centre(o, t, [x for x in owner if x is not None])
        rho, th, ph = self.grid.centres()
        R = head_rotation(pan, 0.0)
        present = []
        for tr in dict.fromkeys(x for x in owner if x is not None):
            parts = [i for i, x in enumerate(owner) if x is tr]
            sel = found[parts[0]].mask.copy()
            for i in parts[1:]:
                sel |= found[i].mask
            obj = describe(occ, sel, rho, th, ph, R) if len(parts) > 1 else found[parts[0]]
            self._continue(tr, obj, sel, t, pan, gaze_tilt, dt)
            present.append(tr)
        for idx, o in enumerate(found):
            if owner[idx] is None and idx not in residue:
                tr = ObjectTrack(self._next_id, o.azimuth_deg, o.elevation_deg, o.distance_m,
                                 o.p_max, o.cells, o.extent, round(t, 3), round(t, 3),
                                 round(t, 3))
                self._next_id += 1
                self.tracks.append(tr)
                self._continue(tr, o, o.mask, t, pan, gaze_tilt, 0.0)
                tr.looks = 1
                present.append(tr)
        for tr in self.tracks:
            if tr not in present:
                tr.present = False
                tr.in_view = False
        self._stitch(present)
        return [self._alive(tr) for tr in dict.fromkeys(present)]

    def _alive(self, tr: ObjectTrack | None) -> ObjectTrack | None:
        while tr is not None and tr not in self.tracks:
            tr = getattr(tr, "_joined", None)
        return tr

    def _join(self, keep: ObjectTrack, other: ObjectTrack) -> None:
        """``other`` was part of ``keep`` all along (their cells met)."""
        if other not in self.tracks:
            return
        keep.first_seen_s = min(keep.first_seen_s, other.first_seen_s)
        keep.last_seen_s = max(keep.last_seen_s, other.last_seen_s)
        keep.looks = max(keep.looks, other.looks)
        keep.in_view_s = max(keep.in_view_s, other.in_view_s)
        keep.heard_nats = max(keep.heard_nats, other.heard_nats)
        keep.history = sorted(keep.history + other.history)
        keep.mask = keep.mask | other.mask
        other._joined = keep
        self.tracks.remove(other)

    @staticmethod
    def _gate(o: FoundObject | np.ndarray, q: np.ndarray) -> float | None:
        """The angle (deg) between cluster ``o``'s centre (or the point ``o``) and the point
        ``q`` (m, {PT}) when it lies within the association gate around ``q``
        (MATCH_ANGLE_DEG, MATCH_LOG_DISTANCE), else None."""
        p = o.position if isinstance(o, FoundObject) else np.asarray(o, float)
        ang = math.degrees(math.acos(np.clip(p @ q / (np.linalg.norm(p) * np.linalg.norm(q)),
                                             -1, 1)))
        dl = abs(math.log(max(float(np.linalg.norm(p)), 1e-6)
                          / max(float(np.linalg.norm(q)), 1e-6)))
        return ang if ang < MATCH_ANGLE_DEG and dl < MATCH_LOG_DISTANCE else None

    def _by_centre(self, o: FoundObject, t: float, taken: list) -> ObjectTrack | None:
        best, best_d = None, math.inf
        for tr in self.tracks:
            if tr in taken:
                continue
            ang = self._gate(o, tr.predicted(t))
            if ang is not None and ang < best_d:
                best, best_d = tr, ang
        return best

    def _stitch(self, tracks: list[ObjectTrack]) -> None:
        """A moving track that began after another track was last seen continues that one
        when its own motion, run back in time, passes through where the other was seen (the
        gaze left a moving object and found it again farther on): the older id stays, with
        the newer track's state. Track-to-track association by retrodiction; the newer
        track needs a velocity of its own first."""
        for b in tracks:
            if not b.moving or b not in self.tracks:
                continue
            seen_b = [r for r in b.history if r[4]]
            if not seen_b:
                continue
            tb, *pb = seen_b[0][:4]
            vb = np.asarray(b.velocity_m_s)
            for a in sorted(self.tracks, key=lambda tr: tr.id):
                if a is b or a.id > b.id or a.last_seen_s >= b.first_seen_s:
                    continue
                speed = float(np.linalg.norm(vb))
                if any(np.linalg.norm(np.asarray(r[1:4]) - np.asarray(pb) - vb * (r[0] - tb))
                       <= STITCH_M + STITCH_SPEED_ERROR * speed * (tb - r[0])
                       for r in a.history if r[4]):
                    self._continue_as(a, b)
                    break

    def _continue_as(self, keep: ObjectTrack, newer: ObjectTrack) -> None:
        """``newer`` was ``keep`` seen again: ``keep`` takes its state, history and cells."""
        for k in ("azimuth_deg", "elevation_deg", "distance_m", "p_max", "cells", "extent",
                  "last_seen_s", "last_in_map_s", "present", "in_view"):
            setattr(keep, k, getattr(newer, k))
        keep.first_seen_s = min(keep.first_seen_s, newer.first_seen_s)
        keep.looks += newer.looks
        keep.in_view_s += newer.in_view_s
        keep.heard_nats = max(keep.heard_nats, newer.heard_nats)
        keep.history = sorted(keep.history + newer.history)
        keep.mask = keep.mask | newer.mask     # what the older one left is its residue
        keep.fit_velocity()
        newer._joined = keep
        self.tracks.remove(newer)

    def _follow_movers(self, found: list[FoundObject], owner: list, t: float) -> set[int]:
        """A moving track continues with the clusters at its predicted position, not with
        what its old cells still hold: of the clusters overlapping it, those within the gate
        of its prediction are the object; when there are none, a cluster that overlaps no
        track and lies within the gate is; the others it overlaps are residue (the map's
        memory of where it was, cleared once seen free), neither part of it nor given an id
        of their own. With nothing at its prediction it keeps what it overlaps (out of view
        the map holds it). ``owner`` is updated; returns the residue's indices."""
        residue: set[int] = set()
        for tr in dict.fromkeys(x for x in owner if x is not None and x.moving):
            q = tr.predicted(t)
            mine = [i for i, x in enumerate(owner) if x is tr]
            at = [i for i in mine if self._gate(found[i], q) is not None]
            if not at:
                near = [(self._gate(found[i], q), i) for i, x in enumerate(owner)
                        if x is None and i not in residue]
                near = [h for h in near if h[0] is not None]
                if not near:
                    continue          # out of view the map holds it where it was: memory
                at = [min(near)[1]]
                owner[at[0]] = tr
            for i in mine:
                if i not in at:       # not a part of it: what its old cells still hold
                    owner[i] = None
                    residue.add(i)
        return residue

    def _continue(self, tr: ObjectTrack, o: FoundObject, sel_map: np.ndarray, t: float,
                  pan: float, gaze_tilt: float, dt: float) -> None:
        tr.set(o)
        neck = self.to_neck(sel_map, pan)
        tr.mask = self._grow(neck)
        tr.heard_nats = max(tr.heard_nats, float(self._heard[neck].sum()))
        seen = self._in_view(o, pan, gaze_tilt)
        e = o.extent
        bounds = tuple(float(x) for k in ("azimuth_deg", "elevation_deg", "distance_m")
                       for x in e.get(k, (math.nan, math.nan)))
        tr.history.append((round(t, 3),) + tuple(float(x) for x in o.position) + (seen,)
                          + bounds)
        tr.fit_velocity()
        tr.last_in_map_s = round(t, 3)
        if seen:
            tr.last_seen_s = round(t, 3)
            tr.in_view_s += dt
            if not tr.in_view:
                tr.looks += 1
        tr.in_view = seen
        tr.present = True

    # ---------------------------------------------------------------------- reports
    def report(self, present_only: bool = False) -> list[dict]:
        """The tracks as summary entries, oldest first (only those in the map now with
        ``present_only``)."""
        trs = [tr for tr in self.tracks if tr.present or not present_only]
        return [tr.as_dict() for tr in sorted(trs, key=lambda tr: (tr.first_seen_s, tr.id))]

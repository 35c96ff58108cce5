"""The binaural cue table: fitting, symmetry expansion, save/load, validation."""

import json
import math

import numpy as np
import pytest

from impep.calibration.binaural_table import BinauralTable, BinauralTableError

DEG = math.pi / 180


def head_cues(d, th, ph, cf):
    """A plausible cue field: ITD ∝ sin θ cos φ, ILDs growing with frequency and nearness."""
    tau = 0.15 / 343 * (th + np.sin(th)) * np.cos(ph)
    ild = 12 * np.sin(th) * np.cos(ph) * np.sqrt(cf / 8000) * (1 + 0.2 / d) + 2 * np.sin(ph)
    return tau, ild


def raw_measurements(distances, az, el, cf, reps=6, seed=0):
    rng = np.random.default_rng(seed)
    d, a, e, m = len(distances), len(az), len(el), len(cf)
    tau = np.empty((d, a, e, reps))
    ild = np.empty((d, a, e, reps, m))
    for di, dist in enumerate(distances):
        for ai, th in enumerate(az):
            for ei, ph in enumerate(el):
                t, lv = head_cues(dist, th, ph, cf)
                tau[di, ai, ei] = t + rng.normal(0, 2e-5, reps)
                ild[di, ai, ei] = lv + rng.normal(0, 0.7, (reps, m))
    return tau, ild


PLAN = dict(distances=np.array([0.32, 3.2]), azimuths=np.arange(0, 90, 2) * DEG,
            elevations=np.arange(-25, 26, 10) * DEG, centre_freqs=np.geomspace(300, 8000, 8))


def table(**kw):
    tau, ild = raw_measurements(PLAN["distances"], PLAN["azimuths"], PLAN["elevations"],
                                PLAN["centre_freqs"])
    return BinauralTable.from_measurements(**PLAN, tau=tau, ild=ild, **kw), tau, ild


def test_statistics_per_cell_for_s1_and_s0():
    t, tau, ild = table()
    assert t.plan_shape == (2, 45, 6) and t.n_channels == 8
    assert np.allclose(t.tau_mean[1], tau.mean(-1))
    assert np.allclose(t.tau_std[1], tau.std(-1, ddof=1))
    assert np.allclose(t.ild_mean[1], ild.mean(3))
    c = (1, 7, 2)                                  # S = 0: every other cell's measurements
    others = np.delete(tau.reshape(-1, tau.shape[-1]), np.ravel_multi_index(c, tau.shape[:3]),
                       axis=0).ravel()
    assert t.tau_mean[0][c] == pytest.approx(others.mean())
    assert t.tau_std[0][c] == pytest.approx(others.std(ddof=1))
    assert np.all(t.counts == 6)


def test_symmetry_expansion_covers_the_circle():
    t, _, _ = table()
    full = t.expand_symmetry()
    az = full.azimuths
    assert not full.quadrant and len(az) == 178
    assert np.all(np.diff(az) > 0) and az[0] > -math.pi and az[-1] == pytest.approx(math.pi)
    assert full.expand_symmetry() is full

    def at(deg):
        return int(np.argmin(np.abs(az - deg * DEG)))

    q = int(np.argmin(np.abs(t.azimuths - 36 * DEG)))
    # front-back: 180° − θ has θ's cues; left-right: −θ negates τ and ΔL, keeps σ
    assert np.array_equal(full.tau_mean[1][:, at(144)], t.tau_mean[1][:, q])
    assert np.array_equal(full.tau_mean[1][:, at(-36)], -t.tau_mean[1][:, q])
    assert np.array_equal(full.ild_mean[1][:, at(-144)], -t.ild_mean[1][:, q])
    assert np.array_equal(full.ild_std[1][:, at(-144)], t.ild_std[1][:, q])
    assert np.array_equal(full.tau_mean[1][:, at(0)], t.tau_mean[1][:, 0])   # measured kept
    # S = 0 pooled over the whole circle: ≈ a full-circle calibration's own S = 0
    tau, ild = raw_measurements(PLAN["distances"], t.azimuths, t.elevations, t.centre_freqs)
    quad = np.abs(np.where(np.abs(az) > math.pi / 2, math.pi - np.abs(az), np.abs(az)))
    idx = [int(np.argmin(np.abs(t.azimuths - x))) for x in quad]
    sign = np.where(az < -1e-9, -1.0, 1.0)
    mirrored = BinauralTable.from_measurements(
        PLAN["distances"], az, t.elevations, t.centre_freqs,
        tau[:, idx] * sign[None, :, None, None], ild[:, idx] * sign[None, :, None, None, None],
        quadrant=False)
    assert np.allclose(full.tau_mean[0], mirrored.tau_mean[0], atol=2e-6)
    assert np.allclose(full.tau_std[0], mirrored.tau_std[0], rtol=0.02)
    assert np.allclose(full.ild_std[0], mirrored.ild_std[0], rtol=0.02)
    assert np.abs(full.tau_mean[0]).max() < 0.05 * np.abs(t.tau_mean[1]).max()   # ≈ 0 now


def test_save_load_round_trip(tmp_path):
    t, _, _ = table(meta={"rig": "impep-2", "samplerate": 44100})
    p = t.save(tmp_path / "cues")
    assert p.name == "cues.npz" and not list(tmp_path.glob("*.part"))
    back = BinauralTable.load(p)
    for name in ("distances", "azimuths", "elevations", "centre_freqs", "tau_mean", "tau_std",
                 "ild_mean", "ild_std", "counts"):
        assert np.array_equal(getattr(back, name), getattr(t, name)), name
    assert back.quadrant and back.meta["rig"] == "impep-2" and back.meta["repetitions"] == 6
    with np.load(p) as z:
        head = json.loads(str(z["header"]))
    assert head["format"] == "impep-binaural-table" and head["version"] == 1
    assert head["units"]["tau"] == "s"


def test_load_errors_say_what_to_fix(tmp_path):
    with pytest.raises(BinauralTableError, match="no such binaural table"):
        BinauralTable.load(tmp_path / "missing.npz")
    t, _, _ = table()
    p = t.save(tmp_path / "t.npz")
    with np.load(p) as z:
        arrays = {k: z[k] for k in z.files}
    head = json.loads(str(arrays["header"]))
    head["version"] = 99
    arrays["header"] = np.array(json.dumps(head))
    np.savez(tmp_path / "v99.npz", **arrays)
    with pytest.raises(BinauralTableError, match="version 99"):
        BinauralTable.load(tmp_path / "v99.npz")
    del arrays["tau_std"]
    head["version"] = 1
    arrays["header"] = np.array(json.dumps(head))
    np.savez(tmp_path / "short.npz", **arrays)
    with pytest.raises(BinauralTableError, match="missing arrays tau_std"):
        BinauralTable.load(tmp_path / "short.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(BinauralTableError, match="not a readable"):
        BinauralTable.load(tmp_path / "junk.npz")


def test_validation():
    t, _, _ = table()
    with pytest.raises(BinauralTableError, match="tau_std must be finite and > 0"):
        BinauralTable(**{**_fields(t), "tau_std": np.zeros_like(t.tau_std)})
    with pytest.raises(BinauralTableError, match="ild_mean has shape"):
        BinauralTable(**{**_fields(t), "ild_mean": t.ild_mean[..., :3]})
    with pytest.raises(BinauralTableError, match="quadrant"):
        BinauralTable(**{**_fields(t), "azimuths": t.azimuths + 1.0})
    with pytest.raises(BinauralTableError, match="at least two"):
        BinauralTable.from_measurements(**PLAN, tau=np.zeros((2, 45, 6, 1)),
                                        ild=np.zeros((2, 45, 6, 1, 8)))


def _fields(t):
    return {k: getattr(t, k) for k in ("distances", "azimuths", "elevations", "centre_freqs",
                                       "tau_mean", "tau_std", "ild_mean", "ild_std", "counts")}


def interaural_polar_sources(reps: int = 6) -> np.ndarray:
    """(D, A, E, R, 3) true (ρ, θ, φ) of a plan performed by pan = −θ, tilt = −φ: the source
    at lateral angle θ and polar angle φ, i.e. at azimuth atan2(sin θ, cos θ cos φ) and
    elevation asin(cos θ sin φ) in the head."""
    d, a, e = (PLAN[k] for k in ("distances", "azimuths", "elevations"))
    th, ph = np.meshgrid(a, e, indexing="ij")
    x, y, z = np.sin(th), np.cos(th) * np.sin(ph), np.cos(th) * np.cos(ph)
    az, el = np.arctan2(x, z), np.arcsin(y)
    src = np.empty((len(d), len(a), len(e), reps, 3))
    src[..., 0] = d[:, None, None, None]
    src[..., 1] = az[None, :, :, None]
    src[..., 2] = el[None, :, :, None]
    return src


def test_the_table_keeps_each_cells_true_direction_and_mirrors_it(tmp_path):
    src = interaural_polar_sources()
    t, _, _ = table(source=src)
    # lateral 88°, polar 25°: the source was 2° above the horizon, not 25°
    assert math.degrees(t.cell_elevation[0, -1, -1]) == pytest.approx(
        math.degrees(math.asin(math.cos(88 * DEG) * math.sin(25 * DEG))), abs=1e-6)
    np.testing.assert_allclose(t.cell_azimuth, src[:, :, :, 0, 1], atol=1e-12)
    back = BinauralTable.load(t.save(tmp_path / "t.npz"))
    np.testing.assert_array_equal(back.cell_azimuth, t.cell_azimuth)
    np.testing.assert_array_equal(back.cell_elevation, t.cell_elevation)
    full = t.expand_symmetry()
    # the images of a cell carry its true direction mirrored as its cues are: π − θ (front-
    # back), −θ (left-right), θ − π; its elevation unchanged
    i = 10                                            # plan azimuth 20°
    th = t.cell_azimuth[:, i]
    for image, expected in ((t.azimuths[i], th), (math.pi - t.azimuths[i], math.pi - th),
                            (-t.azimuths[i], -th), (t.azimuths[i] - math.pi, th - math.pi)):
        k = int(np.argmin(np.abs(full.azimuths - image)))
        np.testing.assert_allclose(np.remainder(full.cell_azimuth[:, k] - expected + math.pi,
                                                2 * math.pi) - math.pi, 0.0, atol=1e-12)
        np.testing.assert_allclose(full.cell_elevation[:, k], t.cell_elevation[:, i])


def test_a_table_without_true_directions_reads_as_its_plan():
    t, _, _ = table()
    np.testing.assert_array_equal(t.cell_azimuth[1, :, 0], t.azimuths)
    np.testing.assert_array_equal(t.cell_elevation[0, 3], t.elevations)
    with pytest.raises(BinauralTableError, match="source has shape"):
        table(source=np.zeros((2, 3, 4)))

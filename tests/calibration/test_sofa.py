"""The sweep's responses as a SOFA file: the coordinates, the deconvolution, sofar.verify,
the cues of the stored responses against the cue table, and the round trip through a
fake head read from a SOFA file."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from impep.calibration.binaural import run_binaural
from impep.calibration.binaural_plan import SweepPlan, stimulus, sweep_stimulus
from impep.calibration.binaural_table import BinauralTable
from impep.calibration.hrir import (InverseFilter, hrir_cues, normalised_rms_error,
                                    sofa_cartesian, sofa_spherical, source_direction)
from impep.config import RigConfig, parse_rig
from impep.geometry import HeadGeometry

sofar = pytest.importorskip("sofar")

#: a reduced plan: one distance, 3 azimuths x 2 elevations x 2 repetitions, 0.25 s sweeps
SWEEP_RIG = """
[devices]
scenario = "empty"
[binaural_calibration]
distances_m = [1.0]
azimuth_step_deg = 40
azimuth_count = 3
elevation_step_deg = 20
elevation_count = 2
repetitions = 2
stimulus_s = 0.25
pause_s = 0.05
settle_s = 0.1
stimulus_type = "sweep"
"""


def _centred_geometry() -> HeadGeometry:
    """No offsets: the pan, tilt and interaural axes meet at the microphones' midpoint."""
    return HeadGeometry(tilt_axis_to_eyes=np.zeros(3), mic_left=np.array([0.075, 0.0, 0.0]),
                        mic_right=np.array([-0.075, 0.0, 0.0]))


@pytest.mark.parametrize("theta_deg,phi_deg", [(0, 0), (30, 0), (0, 20), (60, -25), (88, 25),
                                               (45, 15)])
def test_the_source_direction_is_the_pan_tilt_closed_form(theta_deg, phi_deg):
    # the head pans by -theta then tilts by -phi about the panned interaural axis: the fixed
    # source ahead lands at (cos t cos p, sin t, cos t sin p) in (front, left, up)
    th, ph = math.radians(theta_deg), math.radians(phi_deg)
    pos, view = source_direction(_centred_geometry(), -th, -ph, np.array([0.0, 0.0, 2.0]))
    x, y, z = math.cos(th) * math.cos(ph), math.sin(th), math.cos(th) * math.sin(ph)
    assert pos[0] == pytest.approx(math.degrees(math.atan2(y, x)) % 360, abs=1e-9)
    assert pos[1] == pytest.approx(math.degrees(math.asin(z)), abs=1e-9)
    assert pos[2] == pytest.approx(2.0, abs=1e-12)
    np.testing.assert_allclose(view, -np.array([x, y, z]), atol=1e-12)   # faces the head


def test_a_source_to_the_right_is_at_azimuth_above_180_and_offsets_count():
    pos, _ = source_direction(_centred_geometry(), math.radians(30), 0.0,
                              np.array([0.0, 0.0, 1.0]))
    assert pos[0] == pytest.approx(330.0) and pos[1] == pytest.approx(0.0, abs=1e-9)
    # the rig's head: the microphones 12 cm above the tilt axis and 2 cm ahead of it, so a
    # source at the axes' height 0.5 m ahead is seen 14° below, 0.48 m ahead
    pos, _ = source_direction(HeadGeometry(), 0.0, 0.0, np.array([0.0, 0.0, 0.5]))
    assert pos[0] == pytest.approx(0.0, abs=1e-9)
    assert pos[1] == pytest.approx(-math.degrees(math.atan2(0.12, 0.48)), abs=1e-9)
    assert pos[2] == pytest.approx(math.hypot(0.12, 0.48), abs=1e-12)


def test_spherical_and_cartesian_are_inverses():
    rng = np.random.default_rng(3)
    p = rng.normal(size=(50, 3))
    np.testing.assert_allclose(sofa_cartesian(sofa_spherical(p)), p, atol=1e-12)
    assert np.all((sofa_spherical(p)[:, 0] >= 0) & (sofa_spherical(p)[:, 0] < 360))


def test_the_noise_plan_keeps_its_identity_and_the_sweep_has_a_silent_tail():
    cfg = RigConfig().binaural_calibration
    plan = SweepPlan.from_config(cfg)
    assert "stimulus_type" not in plan.as_dict()          # old journals still resume
    sweep = replace(plan, stimulus_type="sweep")
    assert sweep.fingerprint() != plan.fingerprint()
    m = next(iter(plan.measurements()))
    x = stimulus(sweep, m, 0, level=0.25)
    n = int(plan.stimulus * plan.samplerate)
    assert len(x) == n and x.dtype == np.float32
    assert np.all(x[-int(0.1 * plan.samplerate):] == 0)
    body = x[:n - int(0.1 * plan.samplerate)]
    assert np.sqrt(np.mean(body.astype(float) ** 2)) == pytest.approx(0.25, rel=0.02)
    np.testing.assert_array_equal(x, stimulus(sweep, replace(m, repetition=1), 5, 0.25))
    with pytest.raises(ValueError, match="noise, sweep"):
        replace(plan, stimulus_type="chirp")


def test_the_inverse_filter_returns_a_known_response():
    fs = 44100
    plan = SweepPlan((1.0,), (0.0,), (0.0,), 2, stimulus=0.5, samplerate=fs,
                     stimulus_type="sweep")
    x = sweep_stimulus(plan, 0.2)
    # a response: 131.4 samples of flight, a band-limited pulse and an echo
    t = np.arange(400)
    h = np.sinc(0.8 * (t - 131.4)) * np.hanning(400) * 0.8
    h[250] += 0.1
    y = np.stack([np.convolve(x, h)[:len(x)], np.convolve(x, -0.5 * h)[:len(x)]], axis=1)
    est = InverseFilter(x, fs, (20.0, 20000.0)).apply(y, 576)
    f = np.fft.rfftfreq(8192, 1 / fs)
    H = np.fft.rfft(h, 8192)
    E = np.fft.rfft(est, 8192, axis=-1)
    err = np.abs(20 * np.log10(np.abs(E[0]) / np.abs(H)))
    # the band's lower edge takes the response's DC, so its window holds a slow offset
    # whose error falls as 1/f; the ears' ratio (an ILD) is exact
    assert err[(f > 500) & (f < 15000)].max() < 0.2
    assert err[(f > 100) & (f < 500)].max() < 1.0
    band = (f > 100) & (f < 15000)
    np.testing.assert_allclose(E[1][band] / E[0][band], -0.5, atol=1e-3)
    assert np.argmax(np.abs(est[0])) == 131


@pytest.fixture(scope="module")
def round_trip(tmp_path_factory):
    """A: the sphere head's sweep (free field) → a.sofa; B: a head read from a.sofa → b.sofa."""
    w = tmp_path_factory.mktemp("sofa")
    rig = parse_rig(SWEEP_RIG, "sweep.toml")
    quiet = open(w / "log", "w")
    a = run_binaural(rig, fake=True, out=w / "a", localisation_sources=0, sofa=w / "a.sofa",
                     stream=quiet)
    (w / "head.toml").write_text('[scenario]\nname = "sofa_head"\nhead = "a.sofa"\n')
    rig_b = replace(rig, devices=replace(rig.devices, scenario=str(w / "head.toml")))
    b = run_binaural(rig_b, fake=True, out=w / "b", localisation_sources=0,
                     sofa=w / "b.sofa", stream=quiet)
    quiet.close()
    assert a.complete and b.complete and a.sofa and b.sofa
    return w


def test_the_file_passes_sofar_verify(round_trip):
    s = sofar.read_sofa(str(round_trip / "a.sofa"), verbose=False)
    s.verify()
    assert s.GLOBAL_SOFAConventions == "SimpleFreeFieldHRIR"
    assert s.GLOBAL_RoomType == "free field" and s.GLOBAL_RoomDescription == "free field"
    assert s.Data_IR.shape[:2] == (6, 2) and float(s.Data_SamplingRate) == 44100.0
    np.testing.assert_allclose(s.MeasurementDistance, 1.0)
    np.testing.assert_allclose(s.ReceiverPosition[:, :, 0],
                               [[-0.0, 0.075, 0.0], [0.0, -0.075, 0.0]], atol=1e-12)
    # the plan's azimuths are to the left: counter-clockwise, below 180
    assert np.all(s.SourcePosition[:, 0] < 90) and s.SourcePosition[-1, 0] > 60


def test_the_stored_responses_give_the_cue_tables_means(round_trip):
    s = sofar.read_sofa(str(round_trip / "a.sofa"), verbose=False)
    table = BinauralTable.load(round_trip / "a" / "binaural_table.npz")
    tau, ild = hrir_cues(s.Data_IR, float(s.Data_SamplingRate))
    cells = [(0, a, e) for a in range(3) for e in range(2)]       # the file's order
    t_mean = np.array([table.tau_mean[(1,) + c] for c in cells])
    i_mean = np.array([table.ild_mean[(1,) + c] for c in cells])
    # within the extractor's accuracy on one stimulus (10 us, 1 dB): tighter than the
    # table's deviation floors (25 us, 2.5 dB)
    assert np.max(np.abs(tau - t_mean)) < 10e-6
    assert np.max(np.abs(ild - i_mean)) < 1.0
    assert np.max(np.abs(tau)) > 300e-6                            # the test means something


def test_the_round_trip_returns_the_files_responses(round_trip):
    a = sofar.read_sofa(str(round_trip / "a.sofa"), verbose=False)
    b = sofar.read_sofa(str(round_trip / "b.sofa"), verbose=False)
    np.testing.assert_allclose(b.SourcePosition, a.SourcePosition, atol=1e-9)
    assert np.max(normalised_rms_error(b.Data_IR, a.Data_IR)) < 0.05
    ta, _ = hrir_cues(a.Data_IR, 44100.0)
    tb, _ = hrir_cues(b.Data_IR, 44100.0)
    assert np.max(np.abs(tb - ta)) < 1e-6


def test_the_renderer_picks_the_nearest_direction_of_the_nearest_distance(round_trip):
    from impep.calibration.sofa import SofaHead
    from impep.fakes.sim.binaural_render import BinauralRenderer
    from impep.fakes.sim.world import World, load_scenario

    dirs = np.array([[1.0, 0, 0], [0, 1.0, 0], [1.0, 0, 0], [0, 1.0, 0]])
    head = SofaHead("x.sofa", 44100.0, dirs, np.array([1.0, 1.0, 3.0, 3.0]),
                    np.zeros((4, 2, 32)))
    world = World(replace(load_scenario("empty"), head=head))
    r = BinauralRenderer(world, 44100.0)
    # {E}: X left, Y up, Z forward
    v = np.array([[0.0, 0.1, 1.2], [1.0, 0.0, 0.2], [0.1, 0.0, 2.5], [2.9, 0.3, 0.0]])
    np.testing.assert_array_equal(r.sofa_entry(v), [0, 1, 2, 3])


def test_without_sofar_one_line_names_the_extra(tmp_path, monkeypatch, capsys):
    import importlib.util
    import sys

    from impep.calibration.sofa import SofaError, read_sofa_head
    from impep.cli import calibrate
    from impep.cli.common import EXIT_USAGE

    f = tmp_path / "head.sofa"
    f.write_bytes(b"CDF\x01")
    monkeypatch.setitem(sys.modules, "sofar", None)          # import sofar fails
    with pytest.raises(SofaError, match=r"needs sofar: pip install 'impep\[sofa\]'"):
        read_sofa_head(f)
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "sofar" else real(name, *a))
    rc = calibrate.main(["binaural", "--fake", "--out", str(tmp_path / "o"), "--stimulus",
                         "sweep", "--sofa", str(tmp_path / "x.sofa")])
    err = capsys.readouterr().err.strip()
    assert rc == EXIT_USAGE and len(err.splitlines()) == 1
    assert "pip install 'impep[sofa]'" in err and "x.sofa" in err


def test_the_renderer_refuses_a_head_at_another_sample_rate():
    from impep.calibration.sofa import SofaHead
    from impep.fakes.sim.binaural_render import BinauralRenderer
    from impep.fakes.sim.world import ScenarioError, World, load_scenario

    head = SofaHead("dummy.sofa", 48000.0, np.array([[1.0, 0, 0]]), np.array([1.0]),
                    np.zeros((1, 2, 32)))
    world = World(replace(load_scenario("empty"), head=head))
    with pytest.raises(ScenarioError, match=r"dummy.sofa: Data.SamplingRate 48000 Hz.*44100"):
        BinauralRenderer(world, 44100.0)
    with pytest.raises(ScenarioError, match="audio.samplerate"):
        World(replace(load_scenario("empty"), head=head), samplerate=44100.0)


#: the room's far distance: the loudspeaker 3.2 m away, its floor reflection 0.8 m longer
ROOM_RIG = """
[devices]
scenario = "{scenario}"
[binaural_calibration]
distances_m = [3.2]
azimuth_step_deg = 60
azimuth_count = 2
elevation_count = 1
repetitions = 2
stimulus_s = 0.25
pause_s = 0.05
settle_s = 0.1
stimulus_type = "sweep"
{extra}
"""


def _room_sweep(tmp_path, scenario: str, extra: str = ""):
    tmp_path.mkdir(parents=True, exist_ok=True)
    rig = parse_rig(ROOM_RIG.format(scenario=scenario, extra=extra), "room.toml")
    with open(tmp_path / f"{scenario}.log", "w") as quiet:
        r = run_binaural(rig, fake=True, out=tmp_path / scenario, localisation_sources=0,
                         sofa=tmp_path / f"{scenario}.sofa", stream=quiet)
    assert r.complete
    s = sofar.read_sofa(str(tmp_path / f"{scenario}.sofa"), verbose=False)
    return s, hrir_cues(s.Data_IR, float(s.Data_SamplingRate))


def test_a_sweep_in_a_room_stores_the_heads_free_field_responses(tmp_path):
    room, (t_room, i_room) = _room_sweep(tmp_path / "a", "lab")
    free, (t_free, i_free) = _room_sweep(tmp_path / "b", "empty")
    room.verify()
    assert "direct part" in room.GLOBAL_RoomDescription and "RT60 0.5" in room.GLOBAL_RoomDescription
    assert "1.50 ms after the direct sound at 3.2 m" in room.GLOBAL_Comment
    # zero after the window: the floor's reflection (2.3 ms after the direct sound) is out
    onset = np.argmax(np.abs(room.Data_IR).max(axis=1) >= 0.1 * np.abs(room.Data_IR).max(
        axis=(1, 2))[:, None], axis=1)
    for m, n0 in enumerate(onset):
        assert np.all(room.Data_IR[m, :, n0 + int(0.0016 * 44100):] == 0.0)
    # a 1.5 ms window alone moves the free-field ILDs by up to 0.35 dB (it smooths the
    # spectrum over ~700 Hz); the rest of the bound is what the room leaves inside it
    assert np.max(np.abs(i_room - i_free)) < 1.5
    assert np.max(np.abs(t_room - t_free)) < 2e-6
    # the whole response instead: the reflections move the ILDs by several dB
    whole, (_, i_whole) = _room_sweep(tmp_path / "c", "lab", "hrir_window_s = 0")
    assert "reflections within their length" in whole.GLOBAL_RoomDescription
    assert np.max(np.abs(i_whole - i_free)) > 2.5


def test_the_hrir_window_must_be_a_time_after_the_direct_sound():
    from impep.config import ConfigError

    with pytest.raises(ConfigError, match=r"binaural_calibration.hrir_window_s = -0.001 is not "
                                          r"allowed; expected a time >= 0 s"):
        parse_rig("[binaural_calibration]\nhrir_window_s = -0.001\n", "rig.toml")

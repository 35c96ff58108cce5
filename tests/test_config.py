"""The rig file: defaults, the documented example, and one clear line for every bad value."""

import math
import subprocess
import sys

import pytest

from impep.config import (ConfigError, RigConfig, all_keys, documented_keys, example_rig_text,
                          load_rig, parse_rig, with_devices)


def test_defaults_are_the_seed_configuration():
    rig = RigConfig()
    b = rig.bvm
    assert (b.n, b.rho_min, b.rho_max) == (10, 1.0, 2.5)
    assert math.isclose(b.dtheta, math.radians(1)) and math.isclose(b.dphi, math.radians(2))
    plan = rig.binaural_calibration
    assert len(plan.distances) * plan.azimuth_count * plan.elevation_count \
        * plan.repetitions == 10_800


def test_example_documents_every_key_and_parses_to_the_defaults():
    assert documented_keys() == all_keys()
    rig = parse_rig(example_rig_text(), "rig.example.toml")
    assert rig.bvm == RigConfig().bvm
    assert rig.ptu == RigConfig().ptu


def test_degrees_at_the_edge_radians_inside():
    rig = parse_rig("[bvm]\ndtheta_deg = 0.5\n[ptu]\nspeed_deg_s = 30\n")
    assert math.isclose(rig.bvm.dtheta, math.radians(0.5))
    assert math.isclose(rig.ptu.speed, math.radians(30))


@pytest.mark.parametrize("text, words", [
    ("[bvm]\ndtheta_deg = -1\n", ["bvm.dtheta_deg", "-1", "> 0"]),
    ("[bvm]\nn = 2.5\n", ["bvm.n", "2.5", "int"]),
    ("[bvm]\ndthetta_deg = 1\n", ["unknown key bvm.dthetta_deg", "dtheta_deg"]),
    ("[bvmm]\n", ["unknown section [bvmm]", "bvm"]),
    ("[bvm]\nrho_min_m = 3.0\n", ["rho_max_m", "greater"]),
    ("[bvm]\ndtheta_deg = 0.7\n", ["dtheta_deg", "whole cells"]),
    ("[ptu]\npan_sign = 2\n", ["ptu.pan_sign", "1 or -1"]),
    ("[ptu]\nbaudrate = 9601\n", ["ptu.baudrate", "9601"]),
    ("[devices]\nptu = \"\"\n", ["devices.ptu", "fake://"]),
    ("[head]\nmic_left_m = [1, 2]\n", ["head.mic_left_m", "3 numbers"]),
    ("[audio]\nsamplerate = 22050\n", ["audio.samplerate", "44100"]),
    ("[cameras]\nmatcher = \"sgbm\"\n", ["cameras.matcher", "'sgbm'", "c2f or coarse"]),
    ("[bvm\n", ["not valid TOML"]),
])
def test_bad_values_name_file_key_value_and_what_is_allowed(text, words):
    with pytest.raises(ConfigError) as err:
        parse_rig(text, "lab.toml")
    msg = str(err.value)
    assert msg.startswith("lab.toml: ")
    assert "\n" not in msg
    for w in words:
        assert w in msg


def test_missing_file_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="no such rig file"):
        load_rig(tmp_path / "nope.toml")


def test_frozen_and_replaceable():
    rig = RigConfig()
    with pytest.raises(Exception):
        rig.bvm.n = 3  # type: ignore[misc]
    assert with_devices(rig, ptu="/dev/ttyUSB0").devices.ptu == "/dev/ttyUSB0"
    assert rig.devices.ptu == "fake://"


def test_impep_run_bad_config_prints_one_line_and_exits_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[bvm]\nn = 0\n")
    proc = subprocess.run([sys.executable, "-m", "impep.cli.run", "--config", str(bad),
                           "--check"], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert str(bad) in lines[0] and "bvm.n" in lines[0] and "0" in lines[0]
    assert "Traceback" not in proc.stderr


def test_the_matcher_key_reaches_the_stereo_rig():
    import math as m

    from impep.bvm.live import open_rig
    assert RigConfig().cameras.matcher == "c2f"
    opened = open_rig(parse_rig("[cameras]\nmatcher = \"coarse\"\n", "lab.toml"), fake=True,
                      scenario="lab", rate=m.inf)
    try:
        assert opened.stereo_rig.matcher == "coarse"
    finally:
        opened.close()

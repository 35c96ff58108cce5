"""impep-run: the example rig on the simulated rig (--fake --config), and what --config alone
refuses."""

from __future__ import annotations

import math

from impep.bvm.live import open_rig
from impep.cli import run
from impep.cli.common import EXIT_USAGE
from impep.config import example_rig_text, parse_rig


def test_the_example_rig_without_fake_points_to_fake(tmp_path, capsys):
    p = tmp_path / "rig.toml"
    p.write_text(example_rig_text())
    assert run.main(["--config", str(p), "--duration", "1"]) == EXIT_USAGE
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(p) in err and "--fake" in err


def test_fake_with_a_rig_file_uses_its_grid_and_says_which_devices_it_ignores():
    rig = parse_rig('[devices]\nptu = "/dev/ttyUSB0"\nimu = "socket://10.0.0.5:4000"\n'
                    '[bvm]\nn = 5\n[cameras]\nwidth = 320\nheight = 240\nfocal_px = 350.0\n',
                    "my-rig.toml")
    opened = open_rig(rig, fake=True, scenario="lab", rate=math.inf)
    try:
        assert any("my-rig.toml" in n and "devices.ptu = '/dev/ttyUSB0'" in n
                   and "devices.imu" in n and "not opened" in n for n in opened.notes)
        assert opened.ptu.fake is not None          # the emulator behind a pty, not the port
        assert opened.stereo_rig.width == 320
    finally:
        opened.close()


def test_fake_and_config_are_accepted_together(tmp_path):
    p = tmp_path / "rig.toml"
    p.write_text(example_rig_text())
    args = run.build_parser().parse_args(["--fake", "--config", str(p)])
    assert args.fake and args.config == str(p)

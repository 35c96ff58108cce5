"""impep-calibrate stereo: files on success, one clear line and no file on failure."""

import numpy as np
import pytest

from impep.cli.calibrate import main
from impep.vision import StereoRig


def test_fake_calibration_writes_the_files(tmp_path, capsys):
    out = tmp_path / "cal"
    assert main(["stereo", "--fake", "--out", str(out), "--views", "7"]) == 0
    text = capsys.readouterr().out
    assert sorted(p.name for p in out.iterdir()) == ["left.yaml", "right.yaml", "stereo.yaml"]
    assert "| view | frame | RMS left (px)" in text and "sigma_min" in text
    # the printed comparison with the renderer stays within the 0.5 %
    line = next(l for l in text.splitlines() if l.startswith("renderer:"))
    errors = [float(tok.strip("(%),")) for tok in line.split() if tok.startswith("(")]
    assert len(errors) == 2 and all(abs(e) < 0.5 for e in errors)
    rig = StereoRig.load(out / "stereo.yaml")
    assert rig.width == 640 and rig.height == 480 and np.isfinite(rig.sigma_min)


def test_bad_usage_exits_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["stereo", "--out", str(tmp_path)])          # neither --fake nor --config
    assert exc.value.code == 2
    assert main(["stereo", "--fake", "--out", str(tmp_path), "--views", "2"]) == 2
    assert "need at least 3 views" in capsys.readouterr().err
    bad = tmp_path / "rig.toml"
    bad.write_text("[stereo_calibration]\nboard_cols = 2\n")
    assert main(["stereo", "--config", str(bad), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "board_cols" in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()


def test_a_target_never_seen_exits_1_and_writes_nothing(tmp_path, capsys):
    rig = tmp_path / "rig.toml"
    rig.write_text('[devices]\nstereo = "fake://"\nscenario = "lab"\n'
                   '[cameras]\nwidth = 320\nheight = 240\nfocal_px = 350.0\nfps = 5.0\n')
    out = tmp_path / "cal"
    code = main(["stereo", "--config", str(rig), "--out", str(out), "--timeout", "0.5"])
    err = capsys.readouterr().err
    assert code == 1
    assert "never seen" in err and "no file written" in err
    assert not out.exists() or not any(out.iterdir())


def test_out_must_be_a_directory(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("")
    assert main(["stereo", "--fake", "--out", str(f)]) == 2
    assert "is not a directory" in capsys.readouterr().err

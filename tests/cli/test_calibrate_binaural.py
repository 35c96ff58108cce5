"""impep-calibrate: -v before or after the subcommand; the sweep's progress lines say a
measured rate (never the set-up's), and options --resume cannot honour are refused."""

from __future__ import annotations

import io

import pytest

from impep.cli import calibrate
from impep.cli.common import EXIT_USAGE


@pytest.mark.parametrize("argv", [["-v", "stereo", "--fake", "--out", "X", "--views", "2"],
                                  ["stereo", "-v", "--fake", "--out", "X", "--views", "2"],
                                  ["stereo", "--fake", "--out", "X", "--views", "2", "-v"]])
def test_verbose_before_or_after_the_subcommand(argv, tmp_path, capsys):
    argv = [str(tmp_path / "o") if a == "X" else a for a in argv]
    parser, _ = calibrate.build_parser()
    assert parser.parse_args(argv).verbose is True
    assert calibrate.main(argv) == EXIT_USAGE
    assert "need at least 3 views" in capsys.readouterr().err


def test_without_verbose_it_is_off():
    parser, _ = calibrate.build_parser()
    assert parser.parse_args(["binaural", "--fake", "--out", "x"]).verbose is False


def test_resume_refuses_a_seed(tmp_path, capsys):
    rc = calibrate.main(["binaural", "--fake", "--out", str(tmp_path), "--resume", "--seed",
                         "5"])
    err = capsys.readouterr().err.strip()
    assert rc == EXIT_USAGE and "--seed" in err and len(err.splitlines()) == 1


class _Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_progress_lines_say_a_measured_rate(monkeypatch):
    """Set-up took 30 s, then 30 measurements a second: the first line written to a log
    says ~30/s and an ETA at that pace (the old line said 0.5 meas/s, ETA 2:50:19)."""
    from impep.calibration import binaural_sweep as bs
    from impep.calibration.binaural_plan import SweepPlan
    from impep.config import RigConfig

    rig = RigConfig()
    plan = SweepPlan.from_config(rig.binaural_calibration, rig.audio.samplerate)
    clock = _Clock()
    monkeypatch.setattr(bs.time, "monotonic", clock)
    stream = io.StringIO()
    prog = bs.Progress(plan, plan.size, 0, stream=stream, every_s=10.0)
    clock.t += 30.0                                    # devices, kernels, first pipeline
    ms = list(plan.measurements())
    for k in range(40):
        clock.t += 1 / 30
        prog.update(ms[k], 1e-4)
    lines = stream.getvalue().splitlines()
    assert lines, "a line once the rate is measured"
    first = lines[0]
    rate = float(first.split("meas/s")[0].split()[-1])
    assert rate == pytest.approx(30.0, rel=0.05), first
    eta = first.split("ETA ")[1].split()[0]
    h, mi, s = (int(x) for x in eta.split(":"))
    assert (h * 3600 + mi * 60 + s) == pytest.approx((plan.size - 8) / 30, rel=0.05), first


def test_progress_on_a_terminal_says_measuring_before_a_rate(monkeypatch):
    from impep.calibration import binaural_sweep as bs
    from impep.calibration.binaural_plan import SweepPlan
    from impep.config import RigConfig

    rig = RigConfig()
    plan = SweepPlan.from_config(rig.binaural_calibration, rig.audio.samplerate)
    clock = _Clock()
    monkeypatch.setattr(bs.time, "monotonic", clock)

    class Tty(io.StringIO):
        def isatty(self):
            return True
    stream = Tty()
    prog = bs.Progress(plan, plan.size, 0, stream=stream)
    clock.t += 30.0
    prog.update(next(plan.measurements()), 1e-4)
    assert "rate: measuring" in stream.getvalue()
    assert "meas/s" not in stream.getvalue()

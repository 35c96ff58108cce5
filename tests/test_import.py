"""`import impep` stays light: no cv2, sounddevice or numba until a backend is used."""

import subprocess
import sys

HEAVY = ("cv2", "sounddevice", "numba")


def _loaded(modules: str) -> set[str]:
    code = (f"import sys; import {modules}; "
            f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120, check=True).stdout.strip()
    return set(filter(None, out.split(",")))


def test_import_impep_and_its_interfaces_is_light():
    assert _loaded("impep, impep.config, impep.geometry, impep.clock, impep.drivers, "
                   "impep.drivers.ptu, impep.drivers.ptu_codec, impep.drivers.rig_devices, impep.bvm, "
                   "impep.bvm.live, impep.net.wire, impep.net.keys") == set()


def test_the_cli_help_is_light():
    assert _loaded("impep.cli.run, impep.cli.common") == set()

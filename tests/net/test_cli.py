"""``--serve`` is part of impep-run's own parser."""

import threading

from impep.cli.run import build_parser
from impep.cli.serve import serve
from impep.config import load_rig
from impep.drivers import open_pantilt

from .conftest import free_port


def test_serve_from_impep_run_parser(rig_file, capsys):
    p = build_parser()
    port = free_port()
    args = p.parse_args(["--serve", "ptu", "--config", str(rig_file), "--duration", "4",
                         "--listen", f"tcp/127.0.0.1:{port}", "--heartbeat-timeout", "0.3"])
    result = {}
    t = threading.Thread(target=lambda: result.update(code=serve(load_rig(args.config), args)),
                         daemon=True)
    t.start()
    try:
        ptu = open_pantilt(f"zenoh://127.0.0.1:{port}/ptu", timeout=3.0)
        try:
            assert ptu.limits[0][0] < 0
        finally:
            ptu.close()
    finally:
        t.join(timeout=15)
    assert not t.is_alive() and result["code"] == 0
    assert "serving ptu on tcp/127.0.0.1:" in capsys.readouterr().err

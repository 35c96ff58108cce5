"""TLS with mutual authentication: a client without the lab's certificate can neither read
the streams nor move the head. Certificates are made here with the openssl command."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from impep.drivers import open_pantilt, open_stereo
from impep.drivers.errors import DeviceNotFound

from .conftest import free_port


def _run(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=30)


def make_pki(d: Path) -> None:
    """A lab CA signing a host and a client certificate; a rogue CA signing another."""
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    ext = ("subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
           "keyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n")
    (d / "leaf.ext").write_text(ext)
    for ca in ("ca", "rogue-ca"):
        _run("req", "-x509", *ec, "-keyout", f"{ca}.key", "-out", f"{ca}.pem", "-days", "2",
             "-subj", f"/CN=impep {ca}", cwd=d)
    for name, ca in (("host", "ca"), ("client", "ca"), ("rogue", "rogue-ca")):
        _run("req", *ec, "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj",
             "/CN=localhost", cwd=d)
        _run("x509", "-req", "-in", f"{name}.csr", "-CA", f"{ca}.pem", "-CAkey", f"{ca}.key",
             "-CAcreateserial", "-out", f"{name}.pem", "-days", "2", "-extfile", "leaf.ext",
             cwd=d)


@pytest.mark.skipif(shutil.which("openssl") is None,
                    reason="no openssl command to make the test certificates")
def test_tls_refuses_a_client_without_the_lab_certificate(start_host, tmp_path):
    pki = tmp_path / "pki"
    pki.mkdir()
    make_pki(pki)
    port = free_port()
    start_host("--listen", f"tls/127.0.0.1:{port}", "--tls-ca", str(pki / "ca.pem"),
               "--tls-cert", str(pki / "host.pem"), "--tls-key", str(pki / "host.key"),
               kinds="ptu,stereo")
    base = f"zenoh://localhost:{port}"
    good = f"?ca={pki / 'ca.pem'}&cert={pki / 'client.pem'}&key={pki / 'client.key'}"
    ptu = open_pantilt(f"{base}/ptu{good}", timeout=5.0)
    cam = open_stereo(f"{base}/stereo{good}", timeout=5.0)
    try:
        assert cam.grab().left.shape == (240, 320)
        ptu.move_to(0.05, 0.0, wait=False)
    finally:
        ptu.close()
        cam.close()
    refused = {
        "no certificate": f"?ca={pki / 'ca.pem'}",
        "a rogue CA's certificate": f"?ca={pki / 'ca.pem'}&cert={pki / 'rogue.pem'}"
                                    f"&key={pki / 'rogue.key'}",
    }
    for why, query in refused.items():
        for kind, opener in (("ptu", open_pantilt), ("stereo", open_stereo)):
            with pytest.raises(DeviceNotFound, match="no device host"):
                opener(f"{base}/{kind}{query}", timeout=0.5)
    # and plain TCP to the TLS port gets nothing either
    with pytest.raises(DeviceNotFound, match="no device host"):
        open_pantilt(f"zenoh://127.0.0.1:{port}/ptu", timeout=0.5)


def test_off_loopback_without_tls_is_refused(tmp_path, rig_file, capsys):
    from impep.cli.serve import main
    code = main(["--serve", "ptu", "--config", str(rig_file), "--listen", "tcp/0.0.0.0:7447",
                 "--duration", "1"])
    assert code == 2
    assert "off loopback without TLS" in capsys.readouterr().err
    code = main(["--serve", "ptu,lamp", "--config", str(rig_file), "--duration", "1"])
    assert code == 2 and "comma list of ptu, imu, audio, stereo" in capsys.readouterr().err

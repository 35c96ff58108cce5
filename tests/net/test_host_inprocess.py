"""The device host as a library (DeviceHost) with its client in the same process: a device
failing on the host reaches the client as the host's own words."""

import pytest

from impep.drivers import open_imu
from impep.drivers.errors import DeviceNotFound
from impep.fakes.sim.world import World
from impep.net.host import DeviceHost, HostConfig, ServeError

from .conftest import free_port


def test_a_device_failing_on_the_host_is_reported_to_the_client():
    world = World.from_scenario("lab", rate=1.0)
    imu = open_imu("fake://", world=world, rate_hz=100.0)
    port = free_port()
    host = DeviceHost({"imu": imu}, HostConfig(listen=[f"tcp/127.0.0.1:{port}"]),
                      say=lambda line: None).start()
    remote = open_imu(f"zenoh://127.0.0.1:{port}/imu", timeout=2.0)
    try:
        assert remote.read().counter is not None
        imu.close()                 # the unit gone under the host
        with pytest.raises(DeviceNotFound, match="failed on the device host"):
            for _ in range(1000):
                remote.read(timeout=2.0)
        assert "imu" in host.failed()
    finally:
        remote.close()
        host.close()
        imu.close()


def test_bad_host_configurations_say_what_to_fix():
    with pytest.raises(ServeError, match="heartbeat timeout"):
        HostConfig(heartbeat_timeout=0).validate()
    with pytest.raises(ServeError, match="PROTO/ADDRESS:PORT"):
        HostConfig(listen=["127.0.0.1:7447"]).validate()
    with pytest.raises(ServeError, match="TLS: give the host's certificate"):
        HostConfig(listen=["tls/127.0.0.1:7447"]).validate()
    with pytest.raises(ServeError, match="off loopback without TLS"):
        HostConfig(listen=["tcp/192.0.2.1:7447"]).validate()
    HostConfig(listen=["tcp/192.0.2.1:7447"], insecure=True).validate()
    HostConfig(listen=["tcp/[::1]:7447"]).validate()
    with pytest.raises(ServeError, match="cannot serve"):
        DeviceHost({"lamp": object()})


def test_a_device_unplugged_on_the_host_is_lost_then_back_for_the_client():
    import time

    from impep.drivers import open_pantilt
    from impep.drivers.errors import DeviceLost, DeviceTimeout

    world = World.from_scenario("lab", rate=1.0)
    imu = open_imu("fake://", world=world, rate_hz=100.0, max_retry=0.05)
    ptu = open_pantilt("fake://", world=world, timeout=0.5, max_retry=0.05)
    port = free_port()
    said: list[str] = []
    host = DeviceHost({"imu": imu, "ptu": ptu},
                      HostConfig(listen=[f"tcp/127.0.0.1:{port}"]), say=said.append).start()
    r_imu = open_imu(f"zenoh://127.0.0.1:{port}/imu", timeout=2.0, max_retry=0.05)
    r_ptu = open_pantilt(f"zenoh://127.0.0.1:{port}/ptu", timeout=2.0, max_retry=0.05)
    try:
        r_imu.read()
        r_ptu.position()
        imu.fake.link.unplug()
        ptu.fake.link.unplug()
        for call in (lambda: r_imu.read(timeout=0.5), r_ptu.position):
            end = time.monotonic() + 10
            while True:
                try:
                    call()
                except DeviceLost as exc:
                    assert "away on the device host" in str(exc) or "on the device host" \
                        in str(exc)
                    break
                except DeviceTimeout:
                    pass
                assert time.monotonic() < end, "the loss never reached the client"
                time.sleep(0.05)
        assert any("lost, reconnecting" in line for line in said)
        imu.fake.link.replug()
        ptu.fake.link.replug()
        t0 = time.monotonic()
        for call in (lambda: r_imu.read(timeout=0.5), r_ptu.position):
            while True:
                try:
                    call()
                    break
                except (DeviceLost, DeviceTimeout):
                    assert time.monotonic() - t0 < 10, "never came back"
                    time.sleep(0.05)
        assert time.monotonic() - t0 < 2.0 + 1.0
        assert not host.failed()
    finally:
        r_imu.close()
        r_ptu.close()
        host.close()
        imu.close()
        ptu.close()

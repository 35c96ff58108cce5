"""The one registry of device kinds and their backends, and the ``open_*`` factories.

A URL picks the backend by its scheme; the backend's module is imported only when a device
is opened, so ``import impep`` never pulls in cv2, sounddevice or numba. The URL grammar:
``SCHEME://REST`` picks ``KINDS[kind].backends[SCHEME]``; a path, or a pyserial URL
(``socket://``, ``rfc2217://``, ``loop://``, ``spy://`` …), picks the serial driver (``""``).
"""

from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Callable, Mapping

from .errors import DeviceNotFound
from .interfaces import AudioDevice, Device, InertialSensor, PanTilt, StereoCamera


@dataclass(frozen=True)
class DeviceKind:
    """One kind of device: its name (also the rig file's ``devices.*`` key), a label for
    people, its interface, and its backends (scheme -> ``"module:callable"``)."""

    name: str
    label: str
    interface: type[Device]
    backends: Mapping[str, str]
    urls: str


KINDS: Mapping[str, DeviceKind] = MappingProxyType({k.name: k for k in (
    DeviceKind("ptu", "pan-tilt", PanTilt, MappingProxyType({
        "": "impep.drivers.ptu:PtuDriver",
        "fake": "impep.fakes.ptu:open_fake_pantilt",
        "zenoh": "impep.net.client:open_remote_pantilt",
        "bag": "impep.drivers.bag:open_bag_pantilt"}),
        "/dev/ttyUSB0, socket://host:4000, zenoh://host/ptu, bag://DIR or fake://"),
    DeviceKind("imu", "inertial", InertialSensor, MappingProxyType({
        "": "impep.drivers.xsens:XsensDriver",
        "fake": "impep.fakes.xsens:open_fake_imu",
        "zenoh": "impep.net.client:open_remote_imu",
        "bag": "impep.drivers.bag:open_bag_imu"}),
        "/dev/ttyUSB1, any pyserial URL, zenoh://host/imu, bag://DIR or fake://"),
    DeviceKind("audio", "audio", AudioDevice, MappingProxyType({
        "": "impep.drivers.portaudio:PortAudioBinaural",
        "sounddevice": "impep.drivers.portaudio:PortAudioBinaural",
        "fake": "impep.fakes.audio:open_fake_audio",
        "zenoh": "impep.net.client:open_remote_audio",
        "bag": "impep.drivers.bag:open_bag_audio"}),
        "a PortAudio device name (FA-66), zenoh://host/audio, bag://DIR or fake://"),
    DeviceKind("stereo", "stereo", StereoCamera, MappingProxyType({
        "dc1394": "impep.drivers.stereo.dc1394:open_dc1394",
        "opencv": "impep.drivers.stereo.opencv:open_opencv",
        "replay": "impep.drivers.stereo.replay:open_replay",
        "fake": "impep.fakes.cameras:open_fake_stereo",
        "zenoh": "impep.net.client:open_remote_stereo",
        "bag": "impep.drivers.bag:open_bag_stereo"}),
        "dc1394://GUID,GUID, opencv://INDEX, replay://DIR, zenoh://host/stereo, bag://DIR "
        "or fake://"),
)})

#: schemes that are pyserial URLs, passed through to ``serial.serial_for_url`` unchanged
SERIAL_SCHEMES = frozenset({"socket", "rfc2217", "loop", "spy", "alt", "hwgrep", "cp2110"})


def scheme_of(url: str) -> str:
    """``'fake'`` for ``fake://…``, ``''`` for a device path or a pyserial URL."""
    if "://" not in url:
        return ""
    scheme = url.split("://", 1)[0].lower()
    return "" if scheme in SERIAL_SCHEMES else scheme


def _target(kind: str, url: str) -> str:
    if kind not in KINDS:
        raise ValueError(f"unknown device kind {kind!r}; use one of {', '.join(KINDS)}")
    if not isinstance(url, str) or not url:
        raise ValueError(f"{kind} URL must be a non-empty string, got {url!r}")
    table = KINDS[kind].backends
    scheme = scheme_of(url)
    if scheme not in table:
        known = ", ".join(f"{s}://" for s in table if s) + (", a serial path or pyserial URL"
                                                          if "" in table else "")
        raise ValueError(f"unknown {kind} URL scheme {scheme!r} in {url!r}; use {known}")
    return table[scheme]


def backend_present(kind: str, url: str) -> bool:
    """Whether the backend module for ``url`` is installed (an unknown scheme counts as
    present, so that opening it raises the clear "unknown scheme" error)."""
    try:
        target = _target(kind, url)
    except ValueError:
        return True
    return importlib.util.find_spec(target.split(":")[0]) is not None


def backend(kind: str, url: str) -> Callable[..., Any]:
    """The callable that opens ``url`` as a ``kind`` device."""
    module_name, attr = _target(kind, url).split(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise DeviceNotFound(f"backend {module_name} cannot be imported: {exc}", device=kind,
                             port=url, hint="install the package it names") from exc
    return getattr(module, attr)


def open_device(kind: str, url: str, **opts: Any) -> Device:
    """Open a device of ``kind`` (a key of :data:`KINDS`) from its URL."""
    return backend(kind, url)(url, **opts)


def open_pantilt(url: str, **opts: Any) -> PanTilt:
    """Open a pan-tilt unit: ``/dev/ttyUSB0``, ``socket://host:4000`` or ``fake://``."""
    return open_device("ptu", url, **opts)


def open_imu(url: str, **opts: Any) -> InertialSensor:
    """Open an inertial unit: ``/dev/ttyUSB1``, any pyserial URL, or ``fake://``."""
    return open_device("imu", url, **opts)


def open_audio(url: str, **opts: Any) -> AudioDevice:
    """Open the binaural audio: a PortAudio device name (``FA-66``) or ``fake://``."""
    return open_device("audio", url, **opts)


def open_stereo(url: str, **opts: Any) -> StereoCamera:
    """Open a stereo pair: ``dc1394://GUID``, ``opencv://INDEX``, ``replay://DIR``, ``fake://``."""
    return open_device("stereo", url, **opts)

"""A rig file's device sections as driver options: the one way from the rig file to a driver.

The live loop, ``impep-run --check`` and ``--serve`` and both calibration tools open their
devices through :func:`open_from_rig`, so every documented key of ``[ptu]``, ``[imu]``,
``[cameras]`` and ``[audio]`` reaches the driver the same way on every path.

==========================  ===================================================================
rig key                     driver option
==========================  ===================================================================
``ptu.baudrate``            ``baudrate`` (serial line)
``ptu.timeout``             ``timeout`` (s, any reply)
``ptu.pan_sign/tilt_sign``  ``pan_sign``, ``tilt_sign``
``ptu.speed_deg_s``         ``speed`` (rad/s, set at start-up)
``ptu.clamp``               ``clamp`` (targets beyond the limits clamped, or refused)
``imu.*``                   ``baudrate``, ``stopbits``, ``rate_hz``, ``timeout``
``audio.*``                 ``samplerate``, ``block``, ``channels_in``
``cameras.fps``             ``fps``; ``cameras.pair_tolerance``: ``pair_tolerance``
``cameras.width/height``    ``width``, ``height`` (OpenCV), ``mode`` (IIDC), ``config`` (fake)
``devices.max_outage_s``    ``max_outage`` (every kind: s away before the driver gives up)
``devices.retry_max_s``     ``max_retry`` (every kind: the longest reconnection back-off, s)
==========================  ===================================================================

Keys read elsewhere: ``cameras.calibration`` and ``audio.calibration`` (the live loop loads
them), ``cameras.focal_px`` (the simulated cameras' lens, part of ``config``).
"""

from __future__ import annotations

from typing import Any

from .interfaces import Device
from .registry import KINDS, open_device, scheme_of

#: the rig keys that are not driver options, and who reads them
NOT_DRIVER_OPTIONS = {
    ("cameras", "calibration"): "the live loop loads the stereo calibration",
    ("cameras", "focal_px"): "the simulated cameras' lens (in the fake's config)",
    ("cameras", "matcher"): "the live loop's stereo matcher (open_rig's stereo rig)",
    ("audio", "calibration"): "the live loop loads the binaural cue table",
}


def device_url(rig, kind: str) -> str:
    """The URL the rig file gives for ``kind`` (``devices.<kind>``)."""
    if kind not in KINDS:
        raise ValueError(f"unknown device kind {kind!r}; use one of {', '.join(KINDS)}")
    return getattr(rig.devices, kind)


def device_options(rig, kind: str, url: str | None = None) -> dict[str, Any]:
    """The driver options the rig file's section for ``kind`` gives, for the backend that
    ``url`` (default: the rig's own URL for ``kind``) selects."""
    url = device_url(rig, kind) if url is None else url
    scheme = scheme_of(url)
    recovery = {"max_outage": rig.devices.max_outage, "max_retry": rig.devices.retry_max}
    if kind == "ptu":
        p = rig.ptu
        return {"baudrate": p.baudrate, "timeout": p.timeout, "pan_sign": p.pan_sign,
                "tilt_sign": p.tilt_sign, "speed": p.speed, "clamp": p.clamp, **recovery}
    if kind == "imu":
        i = rig.imu
        return {"baudrate": i.baudrate, "stopbits": i.stopbits, "rate_hz": i.rate_hz,
                "timeout": i.timeout, **recovery}
    if kind == "audio":
        a = rig.audio
        return {"samplerate": a.samplerate, "block": a.block,
                "channels_in": tuple(a.channels_in), **recovery}
    c = rig.cameras
    opts: dict[str, Any] = {"fps": c.fps, "pair_tolerance": c.pair_tolerance, **recovery}
    if scheme == "fake":
        opts["config"] = c                  # the renderer takes size, lens and rate from it
    elif scheme == "opencv":
        opts.update(width=c.width, height=c.height)
    elif scheme == "dc1394":
        opts["mode"] = f"{c.width}x{c.height}_MONO8"
    return opts


def open_from_rig(rig, kind: str, *, url: str | None = None, world=None,
                  **extra: Any) -> Device:
    """Open ``kind`` as the rig file describes it. ``url`` overrides ``devices.<kind>`` (the
    simulated rig passes ``fake://``); ``world`` is the simulated world a fake senses;
    ``extra`` adds options of the caller's own (e.g. ``advance_clock`` for the fake pair)."""
    url = device_url(rig, kind) if url is None else url
    opts = device_options(rig, kind, url)
    if scheme_of(url) == "fake" and world is not None:
        opts["world"] = world
    opts.update(extra)
    return open_device(kind, url, **opts)

"""The key scheme of served devices, shared by the host and its clients.

=========================  ===========  ==================================================
key                        Zenoh        what
=========================  ===========  ==================================================
``PREFIX/host/alive``      publication  the host's heartbeat (4 Hz): devices, failures
``PREFIX/KIND/cmd``        queryable    commands (info; PTU moves, halts, queries, speed;
                                        audio playrec), answered in order by one thread
``PREFIX/KIND/stream``     publication  stereo frames, IMU samples, audio blocks, PTU state
``PREFIX/ptu/heartbeat``   subscriber   the controlling side's heartbeat
=========================  ===========  ==================================================
"""

from __future__ import annotations

DEFAULT_PORT = 7447
DEFAULT_PREFIX = "impep"


def keys(prefix: str, kind: str) -> dict[str, str]:
    """The key expressions of one served device."""
    base = f"{prefix}/{kind}"
    return {"cmd": f"{base}/cmd", "stream": f"{base}/stream", "heartbeat": f"{base}/heartbeat"}


def alive_key(prefix: str) -> str:
    return f"{prefix}/host/alive"

"""Zenoh sessions for the host and its clients: explicit endpoints, no scouting, TLS."""

from __future__ import annotations

import json
import os
from typing import Any

from impep.drivers import DeviceNotFound


def zenoh_config(*, listen: list[str] | tuple[str, ...] = (),
                 connect: list[str] | tuple[str, ...] = (), config_file: str | None = None,
                 tls: dict[str, Any] | None = None):
    """A Zenoh peer configuration with explicit endpoints and no scouting.

    ``config_file``: a Zenoh JSON5 file loaded first (Zenoh's own format: TLS, ACLs …);
    ``tls``: keys of ``transport/link/tls`` (``root_ca_certificate``, ``listen_certificate``,
    ``listen_private_key``, ``connect_certificate``, ``connect_private_key``,
    ``enable_mtls``) set on top.
    """
    import zenoh

    if config_file:
        if not os.path.isfile(config_file):
            raise DeviceNotFound(f"Zenoh configuration file {config_file} does not exist",
                                 device="zenoh", hint="give the path of a JSON5 file")
        conf = zenoh.Config.from_file(config_file)
    else:
        conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    for k, v in (tls or {}).items():
        conf.insert_json5(f"transport/link/tls/{k}", json.dumps(v))
    return conf


def open_session(conf, what: str):
    try:
        import zenoh
    except ImportError as exc:
        raise DeviceNotFound(f"the Zenoh library is missing: {exc}", device=what,
                             hint="pip install 'impep[net]' (eclipse-zenoh)") from None
    try:
        return zenoh.open(conf)
    except Exception as exc:   # zenoh.ZError: bad endpoint, port in use, bad certificate …
        raise DeviceNotFound(f"cannot open a Zenoh session: {exc}", device=what,
                             hint="check the endpoint and the TLS files") from None

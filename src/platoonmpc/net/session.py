"""The Zenoh session of a networked run: peer mode on loopback, no multicast scouting.

By default the world listens on ``tcp/127.0.0.1:<port>`` and every car connects to it
and listens on an ephemeral loopback port of its own; Zenoh's gossip then links the cars
directly (peer to peer: a V2V sample goes from its sender to its receivers without
passing through the world). Multicast scouting is off, so nothing outside the run's own
endpoints is contacted. ``--connect ENDPOINT`` joins an existing Zenoh network instead
(a router, another host): the process connects there.
"""

from __future__ import annotations

import json
import socket

from ..errors import ConfigError

__all__ = ["LOOPBACK", "free_port", "session_config", "open_session", "check_endpoint",
           "publisher"]

LOOPBACK = "127.0.0.1"


def free_port(host: str = LOOPBACK) -> int:
    """A TCP port that is free on ``host`` now (bound and released; Zenoh's listen
    endpoint needs the number, not port 0)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def check_endpoint(endpoint: str, option: str = "--connect") -> str:
    """A Zenoh locator ``proto/address`` (``tcp/127.0.0.1:7447``); ConfigError naming
    ``option`` otherwise."""
    proto, sep, addr = str(endpoint).partition("/")
    if not sep or not proto.isalpha() or not addr:
        raise ConfigError(f"{option}: {endpoint!r} is not a Zenoh endpoint "
                          "(e.g. tcp/127.0.0.1:7447)")
    return endpoint


def session_config(*, listen: list[str] = (), connect: list[str] = ()):
    """A :class:`zenoh.Config`: peer mode, multicast scouting off, these endpoints."""
    import zenoh

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("listen/endpoints", json.dumps([check_endpoint(e, "listen")
                                                      for e in listen]))
    conf.insert_json5("connect/endpoints", json.dumps([check_endpoint(e) for e in connect]))
    return conf


def open_session(*, listen: list[str] = (), connect: list[str] = ()):
    """Open a Zenoh session (see :func:`session_config`).

    Raises
    ------
    ConfigError
        Zenoh refused the configuration or could not bind or reach an endpoint.
    """
    import zenoh

    try:
        return zenoh.open(session_config(listen=listen, connect=connect))
    except zenoh.ZError as err:
        raise ConfigError(f"zenoh: cannot open a session (listen {list(listen)}, connect "
                          f"{list(connect)}): {err}") from None


def publisher(session, key: str, *, block: bool = True):
    """A publisher on ``key``, sent at once (``express``: no batching, the samples are
    small and late ones are useless). ``block``: wait when the link is congested rather
    than drop (the world's ticks, the reports, lockstep's V2V, which must not be lost);
    real time's V2V may be dropped, as a radio would lose it."""
    import zenoh

    cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
    return session.declare_publisher(key, congestion_control=cc, express=True)

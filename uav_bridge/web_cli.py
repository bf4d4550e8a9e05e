"""``--web [HOST:]PORT`` and ``--tiles`` of ``mrta run`` / ``mrta demo``: the live map."""

from __future__ import annotations

import argparse
import contextlib
import sys
from collections.abc import Callable

from uav_bridge.web_server import DEFAULT_HOST, WebServer, is_loopback, parse_web_address

__all__ = ["add_web_options", "open_web", "web_hook"]


def add_web_options(p: argparse.ArgumentParser) -> None:
    """Add ``--web`` and ``--tiles`` (a "live map" group) to a run's parser."""
    g = p.add_argument_group("live map")
    g.add_argument(
        "--web",
        type=parse_web_address,
        metavar="[HOST:]PORT",
        help="serve a live map of the swarm at http://HOST:PORT/ while it flies (vehicles, "
        "routes, victims by status, deliveries; the state as JSON at /api/state, a stream of "
        f"it at /api/events); HOST is {DEFAULT_HOST} unless given, and any other address is "
        "warned about (default: off)",
    )
    g.add_argument(
        "--tiles",
        metavar="URL_TEMPLATE",
        help="map tiles behind the live map, fetched by the browser, e.g. "
        "https://tiles.example/{z}/{x}/{y}.png (default: off, a plain km grid)",
    )


def open_web(args: argparse.Namespace) -> contextlib.AbstractContextManager:
    """The live map's server, listening before any vehicle is touched (or a null context).

    Raises
    ------
    OSError
        The address cannot be listened on (one line, named by the option).
    ValueError
        ``--tiles`` without ``--web``, or a template without ``{z}``, ``{x}`` and ``{y}``.
    """
    tiles = getattr(args, "tiles", None)
    if args.web is None:
        if tiles is not None:
            raise ValueError("--tiles needs --web [HOST:]PORT")
        return contextlib.nullcontext()
    if tiles is not None and not all(k in tiles for k in ("{z}", "{x}", "{y}")):
        raise ValueError(f"--tiles {tiles!r}: the template needs {{z}}, {{x}} and {{y}}")
    host, port = args.web
    try:
        server = WebServer(host, port)
    except OSError as exc:
        raise OSError(f"--web {host}:{port}: cannot listen there ({exc.strerror or exc})") from None
    if not is_loopback(host):
        print(
            f"mrta {args.command}: warning: --web {host}:{port} shows the swarm to every "
            "host that can reach this one (no password)",
            file=sys.stderr,
        )
    print(f"live map: {server.url}", file=sys.stderr, flush=True)
    return server.start()


def web_hook(server, args: argparse.Namespace) -> Callable | None:
    """``LiveOptions.on_state`` for `server` (None without ``--web``)."""
    if not isinstance(server, WebServer):
        return None
    tiles = getattr(args, "tiles", None)

    def attach(source) -> None:
        source.tiles = tiles
        # A delivery or a vehicle lost reaches the page at once, not at the next tick.
        source.ground.on_change(server.wake)
        server.attach(source)

    return attach

"""``--web [HOST:]PORT``: the live map's HTTP server (stdlib only).

One :class:`WebServer` serves the page (``/``, its script and style from the
package's ``web/`` folder), the state as JSON (``/api/state``) and a stream of
it as server-sent events (``/api/events``). A broadcaster thread builds the
state (a :class:`~uav_bridge.web_state.LiveSource`) every `tick_s` seconds, or
at once when woken (:meth:`WebServer.wake`, e.g. on a delivery), and hands the
same encoded bytes to every client: clients never make the run build a state,
however many poll.

Nothing here can hold up an agent: the agents only ever set an event
(:meth:`wake`); each client is served on its own daemon thread with a socket
timeout, and a browser that goes away (broken pipe, reset) ends only its own
thread. Bound to 127.0.0.1 unless another host is asked for.
"""

from __future__ import annotations

import argparse
import ipaddress
import json
import threading
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Any

__all__ = ["DEFAULT_HOST", "WebServer", "is_loopback", "parse_web_address"]

DEFAULT_HOST = "127.0.0.1"
#: Files of the page (package data in uav_bridge/web/) and their content types.
_FILES = {
    "/": ("index.html", "text/html; charset=utf-8"),
    "/index.html": ("index.html", "text/html; charset=utf-8"),
    "/app.js": ("app.js", "text/javascript; charset=utf-8"),
    "/style.css": ("style.css", "text/css; charset=utf-8"),
}


def parse_web_address(text: str) -> tuple[str, int]:
    """``PORT`` or ``HOST:PORT`` (``[v6]:PORT``) -> (host, port); argparse type."""
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = DEFAULT_HOST, text
    host = host.strip("[]") or DEFAULT_HOST
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not 0 <= number <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r} is not [HOST:]PORT with PORT in 0..65535")
    return host, number


def is_loopback(host: str) -> bool:
    """The host only this machine reaches (127.0.0.0/8, ::1, localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class _Handler(BaseHTTPRequestHandler):
    server: _Server
    protocol_version = "HTTP/1.1"
    # A client that stops reading stalls only its own thread, and not for long.
    timeout = 10.0

    def log_message(self, format: str, *args: Any) -> None:
        pass  # the terminal belongs to the live table

    def do_GET(self) -> None:
        web: WebServer = self.server.web
        path = self.path.split("?", 1)[0]
        try:
            if path == "/api/state":
                self._send(200, "application/json", web.latest()[1])
            elif path == "/api/events":
                self._events(web)
            elif path in _FILES:
                name, kind = _FILES[path]
                self._send(200, kind, web.page_file(name))
            else:
                self._send(404, "text/plain; charset=utf-8", b"not found\n")
        except OSError:
            pass  # the browser went away (broken pipe, reset, timeout): nothing to tell anyone

    def _send(self, code: int, kind: str, body: bytes) -> None:
        self.send_response(code)
        self.send_header("Content-Type", kind)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        self.wfile.write(body)

    def _events(self, web: WebServer) -> None:
        self.send_response(200)
        self.send_header("Content-Type", "text/event-stream")
        self.send_header("Cache-Control", "no-store")
        self.send_header("Connection", "close")
        self.end_headers()
        self.close_connection = True
        seen = -1
        web.clients_changed(+1)
        try:
            while True:
                version, body = web.wait_newer(seen, timeout=1.0)
                if version != seen:
                    seen = version
                    self.wfile.write(b"data: " + body + b"\n\n")
                elif not web.stopping:
                    self.wfile.write(b": keep-alive\n\n")  # finds a closed page within 1 s
                if web.stopping:
                    self.wfile.write(b"event: end\ndata: {}\n\n")
                    self.wfile.flush()
                    return
                self.wfile.flush()
        finally:
            web.clients_changed(-1)


class _Server(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True
    web: WebServer


class WebServer:
    """The live map's server; a context manager (stops on exit).

    Parameters
    ----------
    host, port : str, int
        Where to listen (port 0: a free one, see :attr:`port`).
    tick_s : float
        Seconds between two states pushed when nothing wakes the broadcaster;
        a wake pushes at once, but never sooner than 0.1 s (or `tick_s`) after
        the last state.
    idle_state : dict, optional
        What ``/api/state`` says before a source is attached.
    """

    def __init__(
        self,
        host: str = DEFAULT_HOST,
        port: int = 0,
        *,
        tick_s: float = 0.2,
        idle_state: dict | None = None,
    ) -> None:
        self.host, self.tick_s = host, float(tick_s)
        self._httpd = _Server((host, port), _Handler)  # OSError when the port is taken
        self._httpd.web = self
        self.port = int(self._httpd.server_address[1])
        self._source: Callable[[], dict] | None = None
        self._cond = threading.Condition()
        self._version = 0
        self._body = json.dumps(idle_state or {"waiting": True}).encode()
        self._wake = threading.Event()
        self._halt = threading.Event()
        self.min_gap_s = min(0.1, self.tick_s)
        self.stopping = False
        self.pushes = 0
        self.clients = 0
        self.errors: list[str] = []
        self._threads: list[threading.Thread] = []
        self._files: dict[str, bytes] = {}

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def page_file(self, name: str) -> bytes:
        if name not in self._files:
            self._files[name] = resources.files("uav_bridge").joinpath("web", name).read_bytes()
        return self._files[name]

    def start(self) -> WebServer:
        """Serve, on daemon threads (once: a started server is returned as it is)."""
        if self._threads:
            return self
        for target, name in ((self._httpd.serve_forever, "web server"), (self._push, "web push")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def attach(self, source: Callable[[], dict]) -> None:
        """Serve ``source()`` from now on (called on the broadcaster's thread only)."""
        self._source = source
        self.wake()

    def wake(self) -> None:
        """Build and push a state now (safe from any thread; never blocks)."""
        self._wake.set()

    def latest(self) -> tuple[int, bytes]:
        with self._cond:
            return self._version, self._body

    def wait_newer(self, seen: int, timeout: float) -> tuple[int, bytes]:
        """The state after version `seen`, or the same one after `timeout` seconds."""
        with self._cond:
            self._cond.wait_for(lambda: self._version != seen or self.stopping, timeout)
            return self._version, self._body

    def clients_changed(self, delta: int) -> None:
        with self._cond:
            self.clients += delta

    def push_now(self) -> None:
        """Build the state once and hand it to the clients, if it changed."""
        source = self._source
        if source is None:
            return
        try:
            body = json.dumps(source(), allow_nan=False).encode()
        except Exception as exc:  # a page must never end a flight
            if len(self.errors) < 10:
                self.errors.append(f"{type(exc).__name__}: {exc}")
            return
        with self._cond:
            if body != self._body:
                self._body, self._version = body, self._version + 1
                self.pushes += 1
                self._cond.notify_all()

    def _push(self) -> None:
        while not self.stopping:
            self._wake.wait(self.tick_s)
            self._wake.clear()
            if self.stopping:
                return
            self.push_now()
            # Wakes come in bursts (claims, beats): at most one state per gap.
            self._halt.wait(self.min_gap_s)

    def stop(self) -> None:
        """Push the last state, tell the pages the stream ends, and close."""
        if self.stopping:
            return
        self.push_now()
        with self._cond:
            self.stopping = True
            self._cond.notify_all()
        self._wake.set()
        self._halt.set()
        self._httpd.shutdown()
        self._httpd.server_close()
        for t in self._threads:
            t.join(timeout=2.0)

    def __enter__(self) -> WebServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

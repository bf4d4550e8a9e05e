"""The live map in a real headless browser: ``mrta demo --web`` watched by Debian's chromium.

One 5-vehicle demo (vehicle 3 goes silent) is flown through the ``mrta`` command
line while Playwright drives ``/usr/bin/chromium`` (never a browser Playwright
downloads). The page must load without console errors, show every vehicle,
turn a victim "served" within a second of the bridge counting its delivery,
mark the lost vehicle, and leave the flight alone when it is closed.
"""

from __future__ import annotations

import base64
import importlib.util
import math
import os
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from types import SimpleNamespace
from typing import ClassVar

import pytest

CHROMIUM = "/usr/bin/chromium"
if importlib.util.find_spec("playwright") is None:
    pytest.skip("playwright is not installed (pip install -e '.[test]')", allow_module_level=True)
if not os.access(CHROMIUM, os.X_OK):
    pytest.skip(f"no browser: {CHROMIUM} is absent (apt-get install chromium)",
                allow_module_level=True)  # fmt: skip

from playwright.sync_api import sync_playwright  # noqa: E402

from uav_bridge import live_cli  # noqa: E402
from uav_bridge.cli import main  # noqa: E402

VEHICLES, LOST_VEHICLE = 5, 3
DEMO = [
    "demo", "--vehicles", str(VEHICLES), "--tasks", "12", "--seed", "0", "--speedup", "300",
    "--drop", f"{LOST_VEHICLE}:12", "--lost-timeout", "1.5", "--timeout", "120",
    "--web", "127.0.0.1:0", "--quiet", "--no-journal", "--no-map",
]  # fmt: skip
# A 1x1 PNG, what the fixture's tile server answers for every tile.
TILE = base64.b64decode(
    "iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mNk+M9QDwADhgGAWjR9awAAAABJRU5ErkJggg=="
)
ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--no-first-run",
]  # fmt: skip
# Each victim's first moment (browser clock, ms) as "served" in the page's DOM.
WATCH_SERVED = """
window.__served = {};
new MutationObserver(() => {
  for (const e of document.querySelectorAll('[data-victim][data-status="served"]')) {
    if (!(e.dataset.victim in window.__served)) window.__served[e.dataset.victim] = Date.now();
  }
}).observe(document, {subtree: true, childList: true, attributes: true});
"""


def _open(ctx, url: str):
    page = ctx.new_page()
    page.errors = []
    page.on("console", lambda m: page.errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: page.errors.append(str(e)))
    page.goto(url)
    return page


class _Tiles(BaseHTTPRequestHandler):
    """A tile server on loopback: records each z/x/y asked for."""

    asked: ClassVar[list[tuple[int, int, int]]] = []

    def do_GET(self) -> None:
        z, x, y = (int(p) for p in self.path.strip("/").removesuffix(".png").split("/"))
        self.asked.append((z, x, y))
        self.send_response(200)
        self.send_header("Content-Type", "image/png")
        self.send_header("Content-Length", str(len(TILE)))
        self.end_headers()
        self.wfile.write(TILE)

    def log_message(self, *args) -> None:
        pass


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """The demo flying, its server and state source, and a browser page on it."""
    got: dict = {}
    attached = threading.Event()
    counted: dict[int, float] = {}  # victim -> wall time the bridge first counted it
    real_hook = live_cli.web_hook

    def hook(server, args):
        attach = real_hook(server, args)

        def spy(source):
            got["server"], got["source"] = server, source
            attach(source)
            attached.set()

        return spy

    done = threading.Event()

    tiles = ThreadingHTTPServer(("127.0.0.1", 0), _Tiles)
    threading.Thread(target=tiles.serve_forever, daemon=True).start()
    template = f"http://127.0.0.1:{tiles.server_address[1]}/{{z}}/{{x}}/{{y}}.png"

    def fly():
        try:
            got["rc"] = main([*DEMO, "--tiles", template])
        finally:
            done.set()

    def books():  # the bridge's books (ground view and agents'), read every 5 ms
        while not done.is_set():
            if "source" in got:
                now = time.time()
                for tid in got["source"].delivered():
                    counted.setdefault(tid, now)
            time.sleep(0.005)

    with pytest.MonkeyPatch.context() as mp, sync_playwright() as pw:
        ctx = pw.chromium.launch_persistent_context(
            str(tmp_path_factory.mktemp("chromium-profile")),
            executable_path=CHROMIUM,
            headless=True,
            args=ARGS,
            viewport={"width": 1100, "height": 700},
        )
        mp.setattr(live_cli, "web_hook", hook)
        ctx.add_init_script(WATCH_SERVED)
        flight = threading.Thread(target=fly, name="demo", daemon=True)
        flight.start()
        threading.Thread(target=books, name="books", daemon=True).start()
        assert attached.wait(30), "the demo never started its run"
        opened = time.time()
        page = _open(ctx, got["server"].url)
        yield SimpleNamespace(
            ctx=ctx, page=page, opened=opened, counted=counted, done=done, got=got, **got
        )
        done.wait(120)
        ctx.close()
    tiles.shutdown()
    tiles.server_close()


def test_page_loads_clean_and_shows_every_vehicle(live):
    page = live.page
    page.wait_for_function(f"document.querySelectorAll('[data-vehicle]').length === {VEHICLES}")
    ids = page.eval_on_selector_all("[data-vehicle]", "es => es.map(e => +e.dataset.vehicle)")
    assert sorted(ids) == list(range(1, VEHICLES + 1))
    rows = page.eval_on_selector_all("tr[data-vehicle-row]", "es => es.length")
    assert rows == VEHICLES
    assert page.locator("[data-depot]").count() == 1
    statuses = page.eval_on_selector_all("[data-victim]", "es => es.map(e => e.dataset.status)")
    assert statuses and set(statuses) <= {"served", "open", "expiring", "lost"}
    # At least two updates a second reach the page.
    n0 = int(page.get_attribute("body", "data-updates"))
    time.sleep(1.0)
    assert int(page.get_attribute("body", "data-updates")) - n0 >= 2
    assert page.errors == []


def test_tiles_behind_the_map_cover_the_depot(live):
    page = live.page
    page.wait_for_function("document.querySelectorAll('#tiles image').length > 0")
    asked = set(_Tiles.asked)
    assert asked and len({z for z, _, _ in asked}) == 1
    z = next(iter(asked))[0]
    assert 8 <= z <= 15  # a few tens of km across 700 pixels
    state = live.source()
    lat, lon = state["depot"]["lat"], state["depot"]["lon"]
    n = 2**z
    x = int((lon + 180) / 360 * n)
    r = math.radians(lat)
    y = int((1 - math.log(math.tan(r) + 1 / math.cos(r)) / math.pi) / 2 * n)
    assert (z, x, y) in asked  # the depot's own tile
    assert page.errors == []


def test_a_delivery_shows_within_a_second(live):
    page = live.page
    # Deliveries counted once the page was up (earlier ones were on it at load).
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not live.done.is_set():
        after = [t for t, at in live.counted.items() if at > live.opened + 1.0]
        if len(after) >= 3:
            break
        time.sleep(0.1)
    # Judged: the deliveries counted by now, each given its second to show.
    after = {t: at for t, at in dict(live.counted).items() if at > live.opened + 1.0}
    time.sleep(1.0)
    served = {int(k): v / 1000.0 for k, v in page.evaluate("window.__served").items()}
    assert len(after) >= 3, f"too few deliveries while the page was open: {live.counted}"
    lags = {t: served.get(t, float("inf")) - at for t, at in after.items()}
    print(f"delivery -> page lags (s): {sorted(round(v, 3) for v in lags.values())}")
    assert max(lags.values()) < 1.0, lags


def test_the_lost_vehicle_is_marked(live):
    page = live.page
    marker = f'[data-vehicle="{LOST_VEHICLE}"][data-status="lost"]'
    page.wait_for_selector(marker, state="attached", timeout=30_000)
    assert page.locator(f'tr.lost[data-vehicle-row="{LOST_VEHICLE}"]').count() == 1
    assert f"{LOST_VEHICLE} lost" in page.locator(marker).text_content()
    lost = page.eval_on_selector_all(
        '[data-vehicle][data-status="lost"]', "es => es.map(e => +e.dataset.vehicle)"
    )
    assert lost == [LOST_VEHICLE]
    assert "vehicles lost 1" in page.locator("#counts").inner_text()
    assert page.errors == []


def test_closing_the_page_does_not_disturb_the_flight(live):
    server, source = live.server, live.source
    other = _open(live.ctx, server.url)
    other.wait_for_function("+document.body.dataset.updates >= 2")
    at_close = source()["mission_min"]
    assert not live.done.is_set(), "the flight ended before the pages closed: nothing tested"
    other.close()
    live.page.close()
    deadline = time.monotonic() + 5
    while server.clients and time.monotonic() < deadline:
        time.sleep(0.05)
    assert server.clients == 0  # both streams ended on the server's side too
    assert live.done.wait(90), "the flight did not end after the pages closed"
    assert live.got["rc"] == 0
    end = source()
    assert source.ended == "complete" and end["mission_min"] > at_close
    assert end["counts"]["open"] == end["counts"]["expiring"] == 0
    assert all(a.error is None for a in source.agents)
    assert server.errors == [] and other.errors == []

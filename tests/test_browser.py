"""The built book as a reader gets it: files on disk, then pages in headless Chromium.

`make book-test` runs this module on the HTML it has just built, naming the
folder in PANDALAB_HTML. Without that variable (a plain `pytest` run) every
test here skips; with it nothing skips: a missing page or browser fails.

On the whole site: no reference to a CDN or other external script, stylesheet,
image or frame; every relative link, image and frame resolves (anchors too);
every notebook page has a download button, and Binder and Colab buttons only
once repository.url names a real repository (no link to the placeholder). In
Chromium, for each page of PAGES and each replay of REPLAYS: MathJax typeset every formula
without a TeX error and left no raw TeX, every meshcat replay made a WebGL canvas that drew, no
console error or uncaught exception, no request left localhost, and the links
of the live DOM resolve. Screenshots, and a JSON of what was seen on each
page, go to <html>/_screenshots/.

The browser is driven over the Chrome DevTools protocol (websocket-client),
with Debian's chromium (CHROMIUM overrides the path).
"""

from __future__ import annotations

import base64
import functools
import http.server
import io
import json
import os
import re
import shutil
import subprocess
import tempfile
import threading
import time
import urllib.request
from html.parser import HTMLParser
from pathlib import Path
from urllib.parse import unquote, urlsplit

import pytest

# One page per part of the book, the introduction and the API page; a path
# relative to the site root. Extend freely: every check applies to each.
PAGES = (
    "intro.html",
    "modeling/learning-gravity.html",
    "perception-planning/rrt-and-trajectories.html",
    "control/lyapunov-design.html",
    "integration/pick-and-place.html",
    "appendix/api.html",
    "appendix/provenance.html",
)
# meshcat replays opened on their own (they are also checked inside PAGES).
REPLAYS = ("replays/rrt-transfer.html", "replays/pick-and-place.html")

ENV = "PANDALAB_HTML"
CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--use-gl=swiftshader", "--enable-unsafe-swiftshader", "--hide-scrollbars",
    "--remote-debugging-port=0",
)
VIEWPORT = (1280, 900)
PAGE_TIMEOUT = 60.0  # s, load + MathJax of one page on a busy 2-core machine
REPLAY_TIMEOUT = 60.0  # s, until a replay's canvas exists and has a WebGL context
# A drawn scene: at least this fraction of the frame's pixels differ from the
# median colour of their row (meshcat's background is a vertical gradient).
MIN_DRAWN_FRACTION = 0.01

# Hosts of content delivery networks; any reference to one in a built page is
# a page that needs the internet.
CDN_HOST = re.compile(
    r"(^|[.-])cdn[.-]|(^|\.)(unpkg\.com|jsdelivr\.net|cdnjs\.com|googleapis\.com|"
    r"gstatic\.com|bootstrapcdn\.com|code\.jquery\.com|polyfill\.io|cdn\.plot\.ly|"
    r"mathjax\.org|cloudflare\.com|rawgit(hub)?\.com|githack\.com)$",
    re.I,
)
URL_HOST = re.compile(r"(?:https?:)?//([A-Za-z0-9-]+(?:\.[A-Za-z0-9-]+)+)")
CSS_REMOTE = re.compile(r"(url\(\s*['\"]?|@import\s+['\"])(https?:)?//", re.I)
# Attributes that make the browser fetch something (<a href> is only a link).
LOADING_ATTRS = {
    "script": ("src",), "img": ("src", "srcset"), "iframe": ("src",), "frame": ("src",),
    "source": ("src", "srcset"), "video": ("src", "poster"), "audio": ("src",),
    "track": ("src",), "embed": ("src",), "object": ("data",), "input": ("src",),
}
LOADING_LINK_RELS = {"stylesheet", "preload", "modulepreload", "prefetch", "icon",
                     "shortcut", "manifest", "apple-touch-icon"}
LINK_ATTRS = {"a": "href", "link": "href", "img": "src", "iframe": "src", "script": "src",
              "source": "src"}


# --------------------------------------------------------------------- site
@pytest.fixture(scope="module")
def site() -> Path:
    value = os.environ.get(ENV)
    if not value:
        pytest.skip(f"{ENV} is not set: these tests need a built book; `make test` runs "
                    f"them on the one it builds, `make browser-test` on book/_build/html")
    html = Path(value).resolve()
    assert (html / "index.html").is_file(), f"{ENV}={value}: no index.html there"
    return html


def _html_files(root: Path) -> list[Path]:
    return sorted(p for p in root.rglob("*.html") if "_screenshots" not in p.parts)


class _Tags(HTMLParser):
    """Start tags with their attributes, and every id, of one HTML file."""

    def __init__(self) -> None:
        super().__init__(convert_charrefs=True)
        self.tags: list[tuple[str, dict[str, str]]] = []
        self.ids: set[str] = set()

    def handle_starttag(self, tag, attrs):
        attrs = {k: v or "" for k, v in attrs}
        self.tags.append((tag, attrs))
        for key in ("id", "name"):
            if attrs.get(key):
                self.ids.add(attrs[key])


@functools.cache
def _parse(path: Path) -> _Tags:
    parser = _Tags()
    parser.feed(path.read_text(errors="replace"))
    return parser


def _is_remote(url: str) -> bool:
    return bool(re.match(r"^([a-z][a-z0-9+.-]*:)?//", url.strip(), re.I))


def _cdn_hosts(text: str) -> set[str]:
    return {h for h in URL_HOST.findall(text) if CDN_HOST.search(h)}


def _remote_loads(path: Path) -> list[str]:
    found = []
    for tag, attrs in _parse(path).tags:
        names = list(LOADING_ATTRS.get(tag, ()))
        rels = set(attrs.get("rel", "").lower().split())
        if tag == "link" and rels & LOADING_LINK_RELS:
            names.append("href")
        for name in names:
            for url in re.split(r",\s*", attrs.get(name, "")):
                if url and _is_remote(url):
                    found.append(f"<{tag} {name}={url.split()[0]!r}>")
    return found


def test_no_cdn_or_external_resource(site):
    problems = []
    for path in _html_files(site) + sorted(site.rglob("*.css")):
        rel = path.relative_to(site).as_posix()
        text = path.read_text(errors="replace")
        problems += [f"{rel}: CDN host {h}" for h in sorted(_cdn_hosts(text))]
        problems += [f"{rel}: remote url()/@import" for _ in CSS_REMOTE.finditer(text)][:1]
        if path.suffix == ".html":
            problems += [f"{rel}: loads {what}" for what in _remote_loads(path)]
    assert not problems, "the built site needs the internet:\n" + "\n".join(problems)


def _target(site: Path, page: Path, url: str) -> tuple[Path | None, str]:
    """(file a relative URL of `page` points to, its fragment); None if it is not local."""
    if not url or _is_remote(url) or re.match(r"^[a-z][a-z0-9+.-]*:", url, re.I):
        return None, ""
    parts = urlsplit(url)
    if parts.path.startswith("/"):
        path = site / unquote(parts.path).lstrip("/")
    else:
        path = page.parent / unquote(parts.path) if parts.path else page
    if path.is_dir():
        path = path / "index.html"
    return path, unquote(parts.fragment)


def _broken(site: Path, page: Path, url: str) -> str | None:
    path, fragment = _target(site, page, url)
    if path is None:
        return None
    resolved = Path(os.path.normpath(path))
    if site not in resolved.parents and resolved != site:
        return f"{url} leaves the site"
    if not resolved.is_file():
        return f"{url} (no file {resolved.relative_to(site).as_posix()})"
    if fragment and resolved.suffix == ".html" and fragment not in _parse(resolved).ids:
        return f"{url} (no id {fragment!r} in {resolved.relative_to(site).as_posix()})"
    return None


def test_internal_links_resolve(site):
    problems = []
    for page in _html_files(site):
        if page.parent.name == "replays" or "_static" in page.relative_to(site).parts:
            continue  # meshcat's self-contained viewer; the themes' Jinja templates
        rel = page.relative_to(site).as_posix()
        for tag, attrs in _parse(page).tags:
            name = LINK_ATTRS.get(tag)
            if name and attrs.get(name):
                bad = _broken(site, page, attrs[name])
                if bad:
                    problems.append(f"{rel}: <{tag}> {bad}")
    assert not problems, f"{len(problems)} broken internal links:\n" + "\n".join(problems[:50])


def test_pages_to_check_exist(site):
    missing = [p for p in PAGES + REPLAYS if not (site / p).is_file()]
    assert not missing, f"pages of PAGES/REPLAYS not in the built site: {missing}"
    # The browser checks must have something to check.
    texts = {p: (site / p).read_text(errors="replace") for p in PAGES}
    assert any('class="math' in t for t in texts.values()), "no page of PAGES has math"
    assert any('src="../replays/' in t for t in texts.values()), "no page of PAGES has a replay"


def _repository_url(site: Path) -> str:
    """The book's ``repository.url``, from the _config.yml the site was built from."""
    import yaml

    config = site.parent.parent / "_config.yml"
    assert config.is_file(), f"no _config.yml two folders above {site}"
    return yaml.safe_load(config.read_text())["repository"]["url"]


def _launch_links():
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "book" / "_ext" / "launch_links.py"
    spec = importlib.util.spec_from_file_location("launch_links", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_notebook_pages_have_launch_buttons_only_to_a_real_repository(site):
    # Binder and Colab buttons exactly when repository.url names a real repository
    # (book/_ext/launch_links.py); the download button always.
    url = _repository_url(site)
    placeholder = _launch_links().is_placeholder(url)
    notebooks = sorted((site / "_sources").rglob("*.ipynb"))
    assert notebooks, "no notebook in the built site's _sources/"
    problems = []
    for source in notebooks:
        name = source.relative_to(site / "_sources").with_suffix("").as_posix()
        page = site / f"{name}.html"
        hrefs = [a.get("href", "") for tag, a in _parse(page).tags if tag == "a"]
        for what, pattern, wanted in (
            ("Binder", rf"^https://mybinder\.org/v2/gh/[^/]+/[^/]+/[^?]+\?urlpath=lab/tree/"
                       rf"book/{re.escape(name)}\.ipynb$", not placeholder),
            ("Colab", rf"^https://colab\.research\.google\.com/github/[^/]+/[^/]+/blob/"
                      rf"[^/]+/book/{re.escape(name)}\.ipynb$", not placeholder),
            ("download", rf"(^|/)_sources/{re.escape(name)}\.ipynb$", True),
        ):
            found = any(re.search(pattern, h) for h in hrefs)
            if found != wanted:
                problems.append(f"{name}.html: {what} button {'missing' if wanted else 'shown'}"
                                f" (repository.url {url})")
    assert not problems, "\n".join(problems)


def test_no_page_links_to_the_placeholder_repository(site):
    owner = _launch_links().PLACEHOLDER_OWNER
    pattern = re.compile(rf"(github\.com|/gh)/{owner}/|/github/{owner}/")
    problems = []
    for page in _html_files(site):
        for tag, attrs in _parse(page).tags:
            for value in attrs.values():
                if pattern.search(value):
                    problems.append(f"{page.relative_to(site)}: <{tag}> {value}")
    assert not problems, f"{len(problems)} links to the placeholder:\n" + "\n".join(problems[:20])


def _notebook_pages(site: Path) -> list[str]:
    return sorted(p.relative_to(site / "_sources").with_suffix(".html").as_posix()
                  for p in (site / "_sources").rglob("*.ipynb"))


PROVENANCE = re.compile(r'<table class="pandalab-provenance" data-provenance="([^"]*)"')


def test_every_cell_prints_into_one_box(site):
    # (book/_config.yml: nb_merge_streams) A cell's printed lines read as one output.
    problems = []
    for page in _notebook_pages(site):
        text = (site / page).read_text(errors="replace")
        for i, output in enumerate(text.split('<div class="cell_output')[1:]):
            streams = output.count('<div class="output stream')
            if streams > 1:
                problems.append(f"{page}: output {i + 1} in {streams} boxes")
    assert not problems, "\n".join(problems)


def test_every_notebook_page_shows_its_provenance(site):
    # pandalab.provenance's block, as executed: version, commit, date, seeds, time.
    import html as html_lib

    pages = _notebook_pages(site)
    assert pages, "no notebook page"
    problems = []
    for page in pages:
        text = (site / page).read_text(errors="replace")
        found = PROVENANCE.findall(text)
        if len(found) != 1:
            problems.append(f"{page}: {len(found)} provenance blocks")
            continue
        p = json.loads(html_lib.unescape(found[0]))
        if not re.fullmatch(r"\d+\.\d+\.\d+\S*", p["version"]):
            problems.append(f"{page}: version {p['version']!r}")
        if not re.fullmatch(r"[0-9a-f]{7,}( \+ local changes)?|not a git checkout",
                            p["commit"]):
            problems.append(f"{page}: commit {p['commit']!r}")
        if not re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\+00:00", p["executed"]):
            problems.append(f"{page}: date {p['executed']!r}")
        if not p["seconds"] > 0 or not p["cpu_seconds"] > 0:
            problems.append(f"{page}: execution time {p['seconds']} s, {p['cpu_seconds']} s CPU")
        for label in ("pandalab", "commit", "executed", "seeds", "execution time"):
            if f"<th>{label}</th>" not in text:
                problems.append(f"{page}: no '{label}' row shown")
    assert not problems, "\n".join(problems)


def test_appendix_tables_every_notebook_and_the_benchmarks(site):
    text = (site / "appendix" / "provenance.html").read_text(errors="replace")
    table = re.search(r'<table class="[^"]*pandalab-execution-table.*?</table>', text, re.S)
    assert table, "no execution-time table on appendix/provenance.html"
    links = re.findall(r'<a class="reference internal" href="\.\./([^"#]+)"', table.group(0))
    assert sorted(links) == _notebook_pages(site), "one row per notebook page"
    assert re.search(r"all \d+ notebooks", table.group(0))
    results = sorted((Path(__file__).resolve().parents[1] / "benchmarks" / "results")
                     .glob("*.json"))
    assert results
    for path in results:
        assert f">{path.stem}<" in text, f"appendix has no table of {path.name}"
        assert json.loads(path.read_text())["commit"] in text
    assert text.count("pandalab-benchmark") >= len(results)


# ------------------------------------------------------------------ browser
class _Quiet(http.server.SimpleHTTPRequestHandler):
    def log_message(self, *args):
        pass


@pytest.fixture(scope="module")
def base_url(site):
    handler = functools.partial(_Quiet, directory=str(site))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}/"
    server.shutdown()
    server.server_close()


@pytest.fixture(scope="module")
def devtools(site):
    """Port of the DevTools HTTP endpoint of a headless Chromium started for this module."""
    exe = os.environ.get("CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
    assert Path(exe).is_file(), (
        f"no Chromium at {exe}: install Debian's (apt-get install chromium) or set CHROMIUM"
    )
    profile = Path(tempfile.mkdtemp(prefix="pandalab-chromium-"))
    width, height = VIEWPORT
    proc = subprocess.Popen(
        [exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--window-size={width},{height}",
         "about:blank"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )
    port_file = profile / "DevToolsActivePort"
    deadline = time.monotonic() + 30
    while not (port_file.is_file() and port_file.read_text().strip()):
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            err = proc.stderr.read().decode(errors="replace")[-2000:]
            pytest.fail(f"Chromium did not start (exit {proc.poll()}):\n{err}")
        time.sleep(0.05)
    yield int(port_file.read_text().split()[0])
    proc.terminate()
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    shutil.rmtree(profile, ignore_errors=True)


class Tab:
    """One browser tab over the DevTools protocol: commands in, events collected."""

    def __init__(self, port: int) -> None:
        import websocket  # the test extra; imported here so that skips need nothing

        request = urllib.request.Request(f"http://127.0.0.1:{port}/json/new?about:blank",
                                         method="PUT")
        with urllib.request.urlopen(request, timeout=10) as response:
            self.target = json.load(response)
        self.port = port
        self.ws = websocket.create_connection(self.target["webSocketDebuggerUrl"],
                                              suppress_origin=True, timeout=PAGE_TIMEOUT)
        self.events: list[dict] = []
        self._id = 0
        for domain in ("Page", "Runtime", "Log", "Network"):
            self.call(f"{domain}.enable")
        width, height = VIEWPORT
        self.call("Emulation.setDeviceMetricsOverride", width=width, height=height,
                  deviceScaleFactor=1, mobile=False)

    def _receive(self) -> dict:
        message = json.loads(self.ws.recv())
        if "method" in message:
            self.events.append(message)
        return message

    def call(self, method: str, **params):
        self._id += 1
        self.ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            message = self._receive()
            if message.get("id") == self._id:
                if "error" in message:
                    raise RuntimeError(f"{method}: {message['error']}")
                return message.get("result", {})

    def wait_for(self, method: str, timeout: float = PAGE_TIMEOUT) -> dict:
        deadline = time.monotonic() + timeout
        seen = len(self.events)
        for event in self.events:
            if event["method"] == method:
                return event
        while time.monotonic() < deadline:
            self.ws.settimeout(max(0.1, deadline - time.monotonic()))
            self._receive()
            for event in self.events[seen:]:
                if event["method"] == method:
                    return event
            seen = len(self.events)
        raise TimeoutError(f"no {method} within {timeout} s")

    def js(self, expression: str, timeout: float = PAGE_TIMEOUT):
        """Value of a JavaScript expression (a promise is awaited)."""
        self.ws.settimeout(timeout + 5)
        result = self.call("Runtime.evaluate", expression=expression, awaitPromise=True,
                           returnByValue=True, timeout=int(timeout * 1000))
        if "exceptionDetails" in result:
            details = result["exceptionDetails"]
            raise RuntimeError(details.get("exception", {}).get("description") or details)
        return result["result"].get("value")

    def open(self, url: str) -> None:
        self.call("Page.navigate", url=url)
        self.wait_for("Page.loadEventFired")

    def screenshot(self, path: Path) -> bytes:
        png = base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(png)
        return png

    def close(self) -> None:
        self.ws.close()
        with urllib.request.urlopen(
                f"http://127.0.0.1:{self.port}/json/close/{self.target['id']}", timeout=10):
            pass

    # What went wrong in the page, from the collected events.
    def console_errors(self, base: str) -> list[str]:
        out = []
        for event in self.events:
            method, p = event["method"], event["params"]
            if method == "Runtime.consoleAPICalled" and p["type"] in ("error", "assert"):
                text = " ".join(str(a.get("value", a.get("description", ""))) for a in p["args"])
                out.append(f"console.{p['type']}: {text}")
            elif method == "Runtime.exceptionThrown":
                d = p["exceptionDetails"]
                text = d.get("exception", {}).get("description") or d.get("text")
                out.append(f"uncaught: {text} ({d.get('url', '')}:{d.get('lineNumber')})")
            elif method == "Log.entryAdded" and p["entry"]["level"] == "error":
                entry = p["entry"]
                # Chromium asks for /favicon.ico on its own; no page refers to it.
                if entry.get("url") != base + "favicon.ico":
                    out.append(f"log ({entry['source']}): {entry['text']} {entry.get('url', '')}")
        return out

    def external_requests(self, base: str) -> list[str]:
        urls = (e["params"]["request"]["url"] for e in self.events
                if e["method"] == "Network.requestWillBeSent")
        return sorted({u for u in urls
                       if not u.startswith((base, "data:", "blob:", "about:"))})


@pytest.fixture
def tab(devtools):
    t = Tab(devtools)
    yield t
    t.close()


def _slug(page: str) -> str:
    return page.removesuffix(".html").replace("/", "--")


MATH_JS = r"""
(async () => {
  const formulas = document.querySelectorAll('.math');
  if (formulas.length && !(window.MathJax && MathJax.startup)) {
    return {formulas: formulas.length, error: 'MathJax did not load'};
  }
  if (window.MathJax && MathJax.startup) { await MathJax.startup.promise; }
  const untypeset = [...formulas].filter(e => !e.querySelector('mjx-container'))
                                 .map(e => e.textContent.trim().slice(0, 80));
  // Raw TeX left in the text a reader sees (code and outputs excluded).
  const skip = 'pre, code, script, style, textarea, mjx-container, .cell_output, .output';
  const walker = document.createTreeWalker(document.body, NodeFilter.SHOW_TEXT);
  const raw = [];
  for (let n = walker.nextNode(); n; n = walker.nextNode()) {
    if (n.parentElement.closest(skip)) continue;
    const m = n.textContent.match(/\$\$|\\\(|\\\[|\\begin\{/);
    if (m) raw.push(n.textContent.trim().slice(0, 80));
  }
  // TeX that MathJax could not parse is shown as a red error box.
  const texErrors = [...document.querySelectorAll('mjx-merror')]
    .map(e => e.getAttribute('data-mjx-error') || e.textContent).slice(0, 5);
  return {formulas: formulas.length,
          containers: document.querySelectorAll('mjx-container').length,
          untypeset, raw, texErrors};
})()
"""

LINKS_JS = """
[...document.querySelectorAll('a[href], link[href], img[src], iframe[src], script[src]')]
  .map(e => e.href || e.src).filter(u => typeof u === 'string')
"""

# Waits until the canvas of a replay (this document, or the iframe number `i`)
# exists with a live WebGL context; returns its box in the viewport.
CANVAS_JS = r"""
new Promise(resolve => {
  const frame = %(frame)s;
  if (frame) frame.scrollIntoView({block: 'center'});
  const start = Date.now();
  (function poll() {
    const doc = frame ? frame.contentDocument : document;
    const canvas = doc && doc.querySelector('canvas');
    const gl = canvas && (canvas.getContext('webgl2') || canvas.getContext('webgl'));
    if (gl && canvas.width > 0) {
      const box = (frame || canvas).getBoundingClientRect();
      resolve({webgl: !gl.isContextLost(), kind: gl.constructor.name,
               box: [box.left, box.top, box.width, box.height]});
    } else if (Date.now() - start > %(timeout)d) {
      resolve({webgl: false, canvas: !!canvas, frame: !!frame});
    } else setTimeout(poll, 100);
  })();
})
"""


def _drawn_fraction(png: bytes, box) -> float:
    """Fraction of the pixels in `box` that differ from the median colour of their row."""
    import numpy as np
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.int16)
    left, top, width, height = (int(round(v)) for v in box)
    crop = img[max(top, 0):max(top, 0) + height, max(left, 0):max(left, 0) + width]
    if crop.size == 0:
        return 0.0
    median = np.median(crop, axis=1, keepdims=True)
    return float((np.abs(crop - median).sum(axis=2) > 24).mean())


def _check_replay(tab: Tab, frame_js: str, shot: Path, label: str,
                  stats: dict) -> list[str]:
    state = tab.js(CANVAS_JS % {"frame": frame_js, "timeout": REPLAY_TIMEOUT * 1000},
                   timeout=REPLAY_TIMEOUT + 5)
    if not state.get("webgl"):
        return [f"{label}: no canvas with a WebGL context ({state})"]
    time.sleep(2.0)  # let the viewer draw a few frames
    drawn = _drawn_fraction(tab.screenshot(shot), state["box"])
    stats.setdefault("replays", []).append(
        {"context": state["kind"], "drawn_fraction": round(drawn, 4), "screenshot": shot.name})
    if drawn < MIN_DRAWN_FRACTION:
        return [f"{label}: the {state['kind']} canvas looks blank "
                f"({drawn:.2%} of its pixels drawn, see {shot.name})"]
    return []


def _live_links(tab: Tab, site: Path, base: str, page: str) -> list[str]:
    problems = []
    for url in sorted(set(tab.js(LINKS_JS))):
        if url.startswith(base):
            bad = _broken(site, site / page, "/" + url[len(base):])
            if bad:
                problems.append(f"broken link {bad}")
    return problems


def _save_stats(path: Path, stats: dict, problems: list[str]) -> None:
    """What the browser saw on one page, beside its screenshots."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({**stats, "problems": problems}, indent=1) + "\n")


# What a reader sees on a page, beyond its math: returns one list per check.
# Text in code and outputs is judged by what it is: code may hold TeX in strings
# and pipes, but an output may not show raw TeX or a pipe table, and no output
# may show a warning. A box "cuts" a line when its content is wider than the box.
LAYOUT_JS = r"""
(async () => {
  if (window.MathJax && MathJax.startup) { await MathJax.startup.promise; }
  const main = document.querySelector('main') || document.body;
  const text = e => (e.innerText || e.textContent || '').trim();
  const short = s => s.replace(/\s+/g, ' ').slice(0, 90);
  const overflow = [];
  const boxes = 'pre, .cell_output, mjx-container[display="true"], table';
  const holders = '.highlight, .cell_output, .math, .pst-scrollable-table-container';
  for (const e of main.querySelectorAll(boxes)) {
    const box = e.closest(holders) || e.parentElement;
    const width = Math.max(e.clientWidth, box.clientWidth);
    if (e.scrollWidth > width + 2) {
      const lines = text(e).split('\n');
      const longest = lines.reduce((a, b) => (b.length > a.length ? b : a), '');
      const tag = e.tagName.toLowerCase();
      overflow.push(`${tag} ${e.scrollWidth}px in ${width}px: ${short(longest)}`);
    }
  }
  const skip = 'pre, code, script, style, textarea, mjx-container, .cell_output, .output';
  const rawTeX = [], pipeTables = [];
  const walker = document.createTreeWalker(main, NodeFilter.SHOW_TEXT);
  for (let n = walker.nextNode(); n; n = walker.nextNode()) {
    const inOutput = n.parentElement.closest('.cell_output, .output');
    if (!inOutput && n.parentElement.closest(skip)) continue;
    const t = n.textContent;
    if (/\$[^$\s][^$]*\$|\\(hat|tilde|frac|mathrm|dot)\b/.test(t)) rawTeX.push(short(t));
    if (/^\s*\|.*\|\s*$/m.test(t) && /\|\s*:?-{3,}/.test(t)) pipeTables.push(short(t));
  }
  const warnings = [...main.querySelectorAll('.cell_output .stderr, .cell_output .output.stderr')]
    .map(e => short(text(e)))
    .concat([...main.querySelectorAll('.cell_output')].map(text)
      .filter(t => /\b\w*(Warning|DeprecationWarning)\b[:(]/.test(t)).map(short));
  const figures = [];
  for (const img of main.querySelectorAll('.cell_output img, figure img')) {
    if (!img.complete) await new Promise(r => { img.onload = img.onerror = r; });
    const svg = /\.svg(\?|$)/i.test(img.src) || img.src.startsWith('data:image/svg');
    const sharp = img.naturalWidth >= 2 * img.clientWidth - 1;
    const figure = img.closest('figure');
    const caption = figure && figure.querySelector('figcaption');
    const name = img.src.split('/').pop().slice(0, 40);
    if (!svg && !sharp) {
      figures.push(`${name}: ${img.naturalWidth}px image shown ${img.clientWidth}px wide`
                   + ' (neither SVG nor 2x)');
    }
    if (!caption || !text(caption)) figures.push(`${name}: no caption`);
  }
  for (const svg of main.querySelectorAll('figure > svg, figure .pandalab-diagram svg')) {
    const caption = svg.closest('figure').querySelector('figcaption');
    if (!caption || !text(caption)) figures.push('an inline SVG figure without a caption');
  }
  const exercises = [];
  for (const cell of main.querySelectorAll('.tag_exercise')) {
    const source = text(cell.querySelector('.cell_input') || cell);
    const what = [[!/answer\s*=\s*None/.test(source), 'has no answer = None'],
                  [/compare\(/.test(source), 'holds its reference answer'],
                  [!/check\.\w+\(\s*answer\b/.test(source), 'calls no checker with answer']];
    for (const [bad, why] of what) if (bad) exercises.push(`${why}: ${short(source)}`);
  }
  // Inline math and the characters glued to it (a comma, a closing bracket, "'s")
  // on one line, as in print: a line of prose never starts with them.
  const orphans = [];
  for (const m of main.querySelectorAll('mjx-container:not([display="true"])')) {
    const math = m.getBoundingClientRect();
    if (!math.height) continue;
    for (const [side, node] of [['after', m.parentElement.nextSibling],
                                ['before', m.parentElement.previousSibling]]) {
      if (!node || node.nodeType !== Node.TEXT_NODE || !node.textContent) continue;
      const t = node.textContent, at = side === 'after' ? 0 : t.length - 1;
      if (/\s/.test(t[at])) continue;
      const range = document.createRange();
      range.setStart(node, at);
      range.setEnd(node, at + 1);
      const glyph = range.getBoundingClientRect();
      if (glyph.height && (glyph.bottom <= math.top || glyph.top >= math.bottom)) {
        orphans.push(`${side} ${short(text(m))}: `
                     + short(side === 'after' ? t : t.slice(-40)));
      }
    }
  }
  const readingTime = !!main.querySelector('.pandalab-reading-time');
  return {overflow, rawTeX, pipeTables, warnings, figures, exercises, orphans, readingTime};
})()
"""


def _full_page_screenshot(tab: Tab, path: Path, max_height: int = 30000) -> None:
    # A viewport as tall as the page (capturing beyond a short one garbles inline SVG).
    width, height = VIEWPORT
    full = min(int(tab.js("document.documentElement.scrollHeight")), max_height)
    tab.call("Emulation.setDeviceMetricsOverride", width=width, height=full,
             deviceScaleFactor=1, mobile=False)
    try:
        time.sleep(0.5)
        png = tab.call("Page.captureScreenshot", format="png")
    finally:
        tab.call("Emulation.setDeviceMetricsOverride", width=width, height=height,
                 deviceScaleFactor=1, mobile=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(base64.b64decode(png["data"]))


def _chapter_pages(site: Path) -> list[str]:
    """Every page of the book's table of contents, as built (reference pages excluded)."""
    import yaml

    toc = yaml.safe_load((site.parent.parent / "_toc.yml").read_text())
    files = [toc["root"]]

    def walk(items):
        for item in items or []:
            if "file" in item:
                files.append(item["file"])
            walk(item.get("sections"))
            walk(item.get("chapters"))

    for part in toc.get("parts", []):
        walk(part.get("chapters"))
    return [f"{f}.html" for f in files
            if not f.startswith(("appendix/api", "appendix/bibliography", "appendix/provenance"))]


def layout_problems(layout: dict, page: str) -> list[str]:
    """The problems LAYOUT_JS found on one page, one line each."""
    problems = [f"{page}: {what}: {item}"
                for what, key in (("cut off", "overflow"), ("raw TeX", "rawTeX"),
                                  ("a pipe table as text", "pipeTables"),
                                  ("a warning in an output", "warnings"),
                                  ("figure", "figures"), ("exercise", "exercises"),
                                  ("broken from its math", "orphans"))
                for item in layout[key]]
    if not layout["readingTime"]:
        problems.append(f"{page}: no reading time under the title")
    return problems


def test_every_page_reads_cleanly(site, base_url, tab):
    # The standard every page keeps (issue 15, item 8): no code, output, formula
    # or table wider than its box; no raw TeX or pipe-table text; no warning in
    # an output; every figure an SVG or a 2x image, with a caption; no exercise
    # cell that shows its reference answer; no line broken between a formula and
    # the comma or bracket that touches it; a reading time on every chapter.
    # PANDALAB_LAYOUT_PAGES="a.html b.html" checks only those, with a screenshot of
    # each whole page (for an author reading a few pages as the reader sees them).
    chosen = os.environ.get("PANDALAB_LAYOUT_PAGES", "").split()
    pages = chosen or _chapter_pages(site)
    assert chosen or len(pages) > 20, f"only {len(pages)} pages in the table of contents"
    problems, seen = [], {}
    for page in pages:
        tab.events.clear()   # so that open() waits for this page's load event
        tab.open(base_url + page)
        layout = tab.js(LAYOUT_JS)
        seen[page] = layout
        problems += layout_problems(layout, page)
        if chosen:
            _full_page_screenshot(tab, site / "_screenshots" / f"{_slug(page)}--full.png")
    _save_stats(site / "_screenshots" / "layout.json", {"pages": seen}, problems)
    assert not problems, f"{len(problems)} problems:\n" + "\n".join(problems)


@pytest.mark.parametrize("page", PAGES)
def test_page_in_browser(page, site, base_url, tab):
    assert (site / page).is_file(), f"{page} is not in the built site"
    shots = site / "_screenshots"
    tab.open(base_url + page)
    problems = []
    math = tab.js(MATH_JS)
    stats = {"page": page, "formulas": math.get("formulas"),
             "mjx_containers": math.get("containers")}
    if math.get("error"):
        problems.append(math["error"])
    else:
        if math["untypeset"]:
            problems.append(f"{len(math['untypeset'])} of {math['formulas']} formulas not "
                            f"typeset, e.g. {math['untypeset'][:3]}")
        if math["raw"]:
            problems.append(f"raw TeX in the text: {math['raw'][:3]}")
        if math["texErrors"]:
            problems.append(f"TeX errors: {math['texErrors']}")
    tab.screenshot(shots / f"{_slug(page)}.png")
    n_replays = tab.js("document.querySelectorAll('iframe[src*=\"replays/\"]').length")
    for i in range(n_replays):
        frame = f"document.querySelectorAll('iframe[src*=\"replays/\"]')[{i}]"
        problems += _check_replay(tab, frame, shots / f"{_slug(page)}--replay{i}.png",
                                  f"replay iframe {i}", stats)
    problems += _live_links(tab, site, base_url, page)
    problems += [f"request outside the site: {u}" for u in tab.external_requests(base_url)]
    problems += tab.console_errors(base_url)
    _save_stats(shots / f"{_slug(page)}.json", stats, problems)
    assert not problems, f"{page}:\n" + "\n".join(problems)
    if page == "perception-planning/rrt-and-trajectories.html":
        assert n_replays >= 1, f"{page} embeds no meshcat replay"


def test_provenance_block_in_browser(site, base_url, tab):
    # A screenshot of one notebook's provenance block, scrolled into view.
    page = "modeling/learning-gravity.html"
    tab.open(base_url + page)
    shown = tab.js("(() => { const t = document.querySelector('table.pandalab-provenance');"
                   " if (!t) return null; t.scrollIntoView({block: 'center'});"
                   " const b = t.getBoundingClientRect(); return [b.width, b.height,"
                   " t.innerText]; })()")
    assert shown, f"{page}: no provenance table in the DOM"
    width, height, text = shown
    assert width > 100 and height > 50, f"provenance table drawn {width} x {height} px"
    assert "execution time" in text and "seeds" in text
    tab.screenshot(site / "_screenshots" / f"{_slug(page)}--provenance.png")
    assert not tab.console_errors(base_url)


@pytest.mark.parametrize("replay", REPLAYS)
def test_replay_in_browser(replay, site, base_url, tab):
    assert (site / replay).is_file(), f"{replay} is not in the built site"
    tab.open(base_url + replay)
    shots, stats = site / "_screenshots", {"page": replay}
    problems = _check_replay(tab, "null", shots / f"{_slug(replay)}.png", replay, stats)
    problems += [f"request outside the site: {u}" for u in tab.external_requests(base_url)]
    problems += tab.console_errors(base_url)
    _save_stats(shots / f"{_slug(replay)}.json", stats, problems)
    assert not problems, f"{replay}:\n" + "\n".join(problems)

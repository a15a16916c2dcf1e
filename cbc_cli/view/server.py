"""The live view's HTTP server: the standard library's threading server, read-only.

Routes (GET and HEAD only; anything else is 405, an unknown path 404):

- ``/`` the page; ``/assets/view.js`` its script; ``/assets/plotly.min.js`` plotly.js from the
  installed plotly wheel (no CDN: a lab's rig PC has no internet);
- ``/api/summary`` the status (docs: Watching a campaign), ``/api/scurve/<i>`` an S-curve's
  points, ``/api/curves`` the FRCs, backbone, fold curves and manifold, ``/api/latest`` the
  latest point's period, ``/api/model`` the model's S-curves (``--model``).

Nothing maps a request onto the filesystem: the routes are a fixed table, so no path (``..``,
encoded or not) reaches a file. On loopback the ``Host`` header must name loopback too (a web
page elsewhere cannot read the view by DNS rebinding).
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import sys
import threading
import time
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Callable, Optional
from urllib.parse import urlsplit

from .data import FileView

LOOPBACK = ("127.0.0.1", "localhost", "::1")
_SCURVE = re.compile(r"^/api/scurve/(\d{1,9})$")


def _asset(name: str) -> bytes:
    return resources.files("cbc_cli.view").joinpath(name).read_bytes()


def _plotly_js() -> bytes:
    """plotly.js as the plotly wheel ships it (plotly/package_data/plotly.min.js)."""
    from plotly.offline import get_plotlyjs

    return get_plotlyjs().encode()


def is_loopback(host: str) -> bool:
    return host in LOOPBACK or host.startswith("127.")


def _clean(value):
    """JSON has no NaN or inf: None in their place."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


class ViewServer(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, view: FileView, host: str, port: int, watched=None):
        self.view = view
        self.watched = watched      # a shared double: when the last /api/summary served began reading (time.time())
        self.assets = {"/": ("text/html; charset=utf-8", _asset("page.html")),
                       "/assets/view.js": ("text/javascript; charset=utf-8", _asset("view.js"))}
        self._plotly: Optional[bytes] = None
        super().__init__((host, port), Handler)

    @property
    def url(self) -> str:
        host, port = self.server_address[:2]
        return f"http://{host}:{port}/"

    def plotly(self) -> bytes:
        if self._plotly is None:
            self._plotly = _plotly_js()
        return self._plotly


class Handler(BaseHTTPRequestHandler):
    server: ViewServer
    server_version = "cbc-view"
    sys_version = ""

    def log_message(self, format, *args):   # the run's terminal is the progress bar's
        pass

    def _send(self, code: int, body: bytes, ctype: str, head: bool = False, cache: bool = False) -> None:
        self.send_response(code)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "max-age=86400" if cache else "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Content-Security-Policy", "default-src 'self'; style-src 'self' 'unsafe-inline'; "
                                                    "script-src 'self' 'unsafe-eval'; img-src 'self' data:")
        self.end_headers()
        if not head:
            self.wfile.write(body)

    def _error(self, code: int, text: str, head: bool = False, allow: bool = False) -> None:
        body = json.dumps({"error": text}).encode()
        self.send_response(code)
        self.send_header("Content-Type", "application/json")
        self.send_header("Content-Length", str(len(body)))
        if allow:
            self.send_header("Allow", "GET, HEAD")
        self.end_headers()
        if not head:
            self.wfile.write(body)

    def _json(self, value, head: bool) -> None:
        self._send(200, json.dumps(_clean(value), separators=(",", ":")).encode(), "application/json", head)

    def _host_ok(self) -> bool:
        if not is_loopback(self.server.server_address[0]):
            return True    # --host said otherwise: the user was warned
        host = (self.headers.get("Host") or "").strip()
        name = host.rsplit(":", 1)[0] if not host.startswith("[") else host[1:host.find("]")]
        return is_loopback(name)

    def _get(self, head: bool) -> None:
        if not self._host_ok():
            return self._error(403, "Host must be the loopback address this page is served on", head)
        path = urlsplit(self.path).path
        view = self.server.view
        try:
            if path in self.server.assets:
                ctype, body = self.server.assets[path]
                return self._send(200, body, ctype, head)
            if path == "/assets/plotly.min.js":
                return self._send(200, self.server.plotly(), "text/javascript; charset=utf-8", head, cache=True)
            if path == "/api/summary":
                asked = time.time()     # the summary holds the file as it was from this moment on
                summary = view.refresh()
                if self.server.watched is not None:
                    self.server.watched.value = asked
                return self._json(summary, head)
            if path == "/api/curves":
                return self._json(view.curves(), head)
            if path == "/api/latest":
                return self._json(view.latest(), head)
            if path == "/api/model":
                return self._json(view.model(), head)
            m = _SCURVE.match(path)
            if m:
                data = view.scurve(int(m.group(1)))
                return self._json(data, head) if data is not None else self._error(404, "no such S-curve", head)
        except Exception as exc:   # the file mid-write in a way not foreseen: say so, keep serving
            return self._error(503, f"{type(exc).__name__}: {exc}", head)
        return self._error(404, "not found", head)

    def do_GET(self):
        self._get(head=False)

    def do_HEAD(self):
        self._get(head=True)

    def _refuse(self):
        self._error(HTTPStatus.METHOD_NOT_ALLOWED, "the view is read-only", allow=True)

    do_POST = do_PUT = do_DELETE = do_PATCH = do_OPTIONS = do_TRACE = do_CONNECT = _refuse


def make_server(path, host: str = "127.0.0.1", port: int = 8050, model: bool = False, watched=None) -> ViewServer:
    """A bound :class:`ViewServer` for the results file ``path`` (raises ResultsError on a missing
    or unreadable file; OSError when the port is taken)."""
    return ViewServer(FileView(path, model=model), host, port, watched)


def serving_line(server: ViewServer, path) -> str:
    return f"serving {server.url} ({os.fspath(path)})"


# -- cbc run --view: the server in a process of its own -------------------------------------

def _child(path, host, port, model, conn, watched) -> None:
    """The view process of ``cbc run --view``: Ctrl-C is the run's (it ends this process when it
    ends); dies with the run (Linux: the kernel's signal; elsewhere: the parent's pid polled)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from ..batch import _die_with_parent

    _die_with_parent()
    parent = os.getppid()
    try:
        server = make_server(path, host, port, model, watched)
    except Exception as exc:   # the port taken, the file gone: the run says it and goes on
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ok", server.server_address[1]))
    conn.close()

    def watch():
        while True:
            threading.Event().wait(1.0)
            if os.getppid() != parent:
                os._exit(0)

    threading.Thread(target=watch, daemon=True).start()
    server.serve_forever(poll_interval=0.25)


class ViewProcess:
    """``cbc run --view``: the page served from a child process while the run lasts (the run's
    own process forks workers and must not run a server thread meanwhile)."""

    def __init__(self, path, host: str, port: int, model: bool = False):
        from ..batch import _context

        ctx = _context()
        parent_conn, child_conn = ctx.Pipe(duplex=False)
        self.watched = ctx.Value("d", 0.0, lock=False)
        self.process = ctx.Process(target=_child, args=(os.fspath(path), host, port, model, child_conn, self.watched),
                                   daemon=True, name="cbc-view")
        self.process.start()
        child_conn.close()
        if not parent_conn.poll(30.0):
            self.stop()
            raise OSError("the view process did not start within 30 s")
        what, value = parent_conn.recv()
        if what != "ok":
            self.stop()
            raise OSError(value)
        self.url = f"http://{host}:{value}/"
        self.port = value

    def watched_since(self, t: float) -> bool:
        """True when a page asked for the summary after ``t`` (time.time())."""
        return self.watched.value > t

    def stop(self, grace_s: float = 0.0) -> None:
        """End the page; with ``grace_s``, where a page is open (it asked in the last 2 s), first
        wait for its next poll (at most ``grace_s``), so that it shows the end."""
        end = time.time()
        if grace_s > 0.0 and self.watched_since(end - 2.0):
            while not self.watched_since(end) and time.time() - end < grace_s and self.process.is_alive():
                time.sleep(0.02)
        if self.process.is_alive():
            self.process.terminate()
        self.process.join(5.0)


def serve_until_interrupted(server: ViewServer, on_stop: Optional[Callable[[], None]] = None) -> None:
    """``cbc view``: serve until Ctrl-C (no traceback)."""
    try:
        server.serve_forever(poll_interval=0.25)
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
        if on_stop is not None:
            on_stop()
    sys.stdout.flush()

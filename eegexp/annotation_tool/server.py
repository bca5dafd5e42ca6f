"""The annotation tool's HTTP server: one page and a few fixed JSON routes, bound to 127.0.0.1.

Only the files of the given session are served, through fixed routes with validated frame
numbers (no request path ever reaches the file system); a request with a bad value gets a
400 and a one-line message.
"""

from __future__ import annotations

import json
import logging
import re
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from urllib.parse import unquote, urlsplit

from ..errors import ConfigError
from .session import MAX_BODY, AnnotationSession, BadRequest

log = logging.getLogger("eegexp.annotate_ui")


ROUTES_GET = {
    re.compile(r"/"): "page",
    re.compile(r"/favicon\.ico"): "favicon",
    re.compile(r"/api/session"): "session",
    re.compile(r"/api/frame/(?P<frame>[^/]+)"): "frame",
    re.compile(r"/api/hints/(?P<frame>[^/]+)"): "hints",
    re.compile(r"/frame/(?P<frame>[^/]+)/color\.png"): "color",
    re.compile(r"/frame/(?P<frame>[^/]+)/depth\.u16"): "depth",
}
ROUTES_POST = {"/api/mark": "mark", "/api/skip": "skip", "/api/undo": "undo"}


def page_html() -> bytes:
    return resources.files("eegexp").joinpath("data/annotate_ui.html").read_bytes()


def make_handler(session: AnnotationSession):
    class Handler(BaseHTTPRequestHandler):
        server_version = "eegexp-annotate"

        def log_message(self, fmt, *args):  # requests to the debug log, not the terminal
            log.debug("%s %s", self.address_string(), fmt % args)

        def _send(self, status: int, body: bytes, ctype: str) -> None:
            self.send_response(status)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            self.send_header("X-Content-Type-Options", "nosniff")
            self.end_headers()
            if self.command != "HEAD":
                self.wfile.write(body)

        def _json(self, obj, status: int = 200) -> None:
            self._send(status, json.dumps(obj).encode(), "application/json")

        def _error(self, status: int, message: str) -> None:
            self._json({"error": message}, status)

        def _dispatch(self, fn) -> None:
            try:
                fn()
            except BadRequest as e:
                self._error(HTTPStatus.BAD_REQUEST, str(e))
            except Exception as e:  # the page shows it; the server keeps running
                log.exception("request %s failed", self.path)
                self._error(HTTPStatus.INTERNAL_SERVER_ERROR, f"{type(e).__name__}: {e}")

        def do_GET(self):
            self._dispatch(self._get)

        def do_HEAD(self):
            self._dispatch(self._get)

        def do_POST(self):
            self._dispatch(self._post)

        def _get(self):
            # fixed routes only: no path of the request ever reaches the file system
            path = urlsplit(self.path).path
            for rx, name in ROUTES_GET.items():  # noqa: B007 (name is used after the loop)
                m = rx.fullmatch(path)
                if m:
                    break
            else:
                return self._error(HTTPStatus.NOT_FOUND, f"not found: {path}")
            if name == "favicon":
                return self._send(HTTPStatus.NO_CONTENT, b"", "image/x-icon")
            if name == "page":
                return self._send(200, page_html(), "text/html; charset=utf-8")
            if name == "session":
                return self._json(session.summary())
            frame = session.check_frame(unquote(m["frame"]))
            if name == "frame":
                return self._json(session.frame_state(frame))
            if name == "hints":
                return self._json(session.hints.get(frame, []))
            if name == "color":
                return self._send(200, session.color_png(frame), "image/png")
            return self._send(200, session.depth_bytes(frame), "application/octet-stream")

        def _post(self):
            path = urlsplit(self.path).path
            if path not in ROUTES_POST:
                return self._error(HTTPStatus.NOT_FOUND, f"not found: {path}")
            try:
                n = int(self.headers.get("Content-Length", "0"))
            except ValueError:
                raise BadRequest("bad Content-Length") from None
            if not 0 < n <= MAX_BODY:
                raise BadRequest(f"a request body of 1 to {MAX_BODY} bytes is expected")
            try:
                body = json.loads(self.rfile.read(n))
            except (json.JSONDecodeError, UnicodeDecodeError):
                raise BadRequest("the body is not JSON") from None
            if not isinstance(body, dict):
                raise BadRequest("the body must be a JSON object")
            action = ROUTES_POST[path]
            if action == "mark":
                return self._json(session.mark(body.get("frame"), body.get("electrode"), body.get("u"), body.get("v")))
            if action == "skip":
                return self._json(session.skip(body.get("frame"), body.get("electrode")))
            return self._json(session.undo(body.get("frame")))

    return Handler


def serve(session: AnnotationSession, port: int = 0) -> ThreadingHTTPServer:
    """A server on 127.0.0.1 (``port`` 0: a free one); call ``serve_forever`` on it."""
    try:
        server = ThreadingHTTPServer(("127.0.0.1", int(port)), make_handler(session))
    except OSError as e:
        raise ConfigError(f"annotate_ui.port: cannot listen on 127.0.0.1:{port}: {e.strerror}") from None
    server.daemon_threads = True
    return server

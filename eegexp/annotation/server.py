"""The annotation tool's HTTP server: one page and a few fixed JSON routes, bound to 127.0.0.1.

Only the files of the given session are served, through fixed routes with validated frame
numbers (no request path ever reaches the file system); a request with a bad value gets a
400 and a one-line message.

Any web page open in the annotator's browser can send requests to a local server, so the
server trusts no request for being local:

- **Host**: every request must name ``127.0.0.1:<port>`` or ``localhost:<port>`` (a page on
  another name that resolves to 127.0.0.1, DNS rebinding, gets 403);
- **state changes** (``POST``) need the per-server token the page carries (header
  ``X-Eegexp-Token``), a JSON content type (a plain HTML form cannot send one), and, where
  the browser sends an ``Origin``, this server's own origin; anything else gets 403 or 415;
- **bodies** are at most ``MAX_BODY`` bytes, parsed by a pydantic model per route: nesting
  deeper than its parser's limit, unknown keys, a boolean or a string where a number is
  expected are refused with 400;
- **timeouts**: a request must arrive in full within ``request_timeout_s`` (a client that
  sends half a body frees its thread then), and a client that goes away is logged, quietly;
- **bounded threads**: at most ``MAX_THREADS`` requests are handled at once; while all are busy
  the server accepts no more connections, and new ones wait in the listen backlog
  (``request_queue_size``), so a flood of requests queues instead of starting a thread each;
- responses may not be framed or embedded by other sites (``X-Frame-Options``,
  ``Cross-Origin-Resource-Policy``).
"""

from __future__ import annotations

import hmac
import json
import logging
import re
import secrets
import sys
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from importlib import resources
from typing import Annotated
from urllib.parse import unquote, urlsplit

from pydantic import BaseModel, ConfigDict, Field, FiniteFloat, ValidationError

from ..core.errors import ConfigError
from .session import MAX_BODY, AnnotationSession, BadRequest

log = logging.getLogger("eegexp.annotate_ui")

TOKEN_HEADER = "X-Eegexp-Token"
TOKEN_PLACEHOLDER = b"{{EEGEXP_TOKEN}}"
REQUEST_TIMEOUT_S = 10.0
MAX_THREADS = 8  # requests handled at once: one annotator's page asks a few at a time (bench/bench_annotate.py)

ROUTES_GET = {
    re.compile(r"/"): "page",
    re.compile(r"/favicon\.ico"): "favicon",
    re.compile(r"/api/session"): "session",
    re.compile(r"/api/frame/(?P<frame>[^/]+)"): "frame",
    re.compile(r"/api/hints/(?P<frame>[^/]+)"): "hints",
    re.compile(r"/frame/(?P<frame>[^/]+)/color\.png"): "color",
    re.compile(r"/frame/(?P<frame>[^/]+)/depth\.u16"): "depth",
}


# --- request bodies ------------------------------------------------------------------------------

class _Body(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid")  # strict: true is not 1, "1" is not 1


Frame = Annotated[int, Field(ge=0)]
Electrode = Annotated[str, Field(min_length=1, max_length=64)]


class MarkBody(_Body):
    frame: Frame
    electrode: Electrode
    u: FiniteFloat
    v: FiniteFloat


class SkipBody(_Body):
    frame: Frame
    electrode: Electrode


class UndoBody(_Body):
    frame: Frame


ROUTES_POST: dict[str, type[_Body]] = {"/api/mark": MarkBody, "/api/skip": SkipBody, "/api/undo": UndoBody}


def parse_body(model: type[_Body], raw: bytes) -> _Body:
    """The body as ``model``, or BadRequest with one line naming the key at fault."""
    try:
        return model.model_validate_json(raw)
    except ValidationError as e:
        err = e.errors()[0]
        if err["type"] == "json_invalid":
            raise BadRequest(f"the body is not JSON the server accepts: {err['msg'].removeprefix('Invalid JSON: ')}") from None
        if err["type"] == "model_type":
            raise BadRequest("the body must be a JSON object") from None
        key = ".".join(map(str, err["loc"]))
        value = f" (got {json.dumps(err['input'])[:40]})" if err["type"] != "missing" else ""
        raise BadRequest(f"{key}: {err['msg'][0].lower()}{err['msg'][1:]}{value}") from None


class Refused(Exception):
    """A request refused before it is looked at (403 or 415, this message)."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status


def page_html(token: str) -> bytes:
    html = resources.files("eegexp").joinpath("data/annotate_ui.html").read_bytes()
    return html.replace(TOKEN_PLACEHOLDER, token.encode())


# --- the server ----------------------------------------------------------------------------------

class AnnotationServer(ThreadingHTTPServer):
    """Knows its token and the names it may be reached by; handles at most ``max_threads`` requests at
    once (the accept loop waits for a free thread); logs clients that go away quietly."""

    daemon_threads = True
    request_queue_size = 128  # the listen backlog: connections waiting while every thread is busy

    def __init__(self, port: int, handler, request_timeout_s: float, max_threads: int | None = None):
        super().__init__(("127.0.0.1", port), handler)
        self.token = secrets.token_urlsafe(32)
        self.request_timeout_s = float(request_timeout_s)
        self.max_threads = int(max_threads or MAX_THREADS)
        self._free = threading.BoundedSemaphore(self.max_threads)
        bound = self.server_address[1]
        self.hosts = {f"127.0.0.1:{bound}", f"localhost:{bound}"}
        self.origins = {f"http://{h}" for h in self.hosts}

    def process_request(self, request, client_address) -> None:
        self._free.acquire()  # released by the request's thread when it is done
        try:
            super().process_request(request, client_address)
        except BaseException:
            self._free.release()
            raise

    def process_request_thread(self, request, client_address) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            self._free.release()

    def handle_error(self, request, client_address) -> None:
        exc = sys.exc_info()[1]
        if isinstance(exc, (ConnectionError, TimeoutError)):
            log.debug("client %s went away: %s", client_address, exc)
        else:
            log.exception("request from %s failed", client_address)


class AnnotationHandler(BaseHTTPRequestHandler):
    """The annotation page's requests, for one session (:func:`make_handler` binds it)."""

    server: AnnotationServer
    server_version = "eegexp-annotate"
    session: AnnotationSession
    timeout = REQUEST_TIMEOUT_S  # on the socket: every read of a request (line, headers, body)

    def log_message(self, fmt, *args):  # requests to the debug log, not the terminal
        log.debug("%s %s", self.address_string(), fmt % args)

    def _send(self, status: int, body: bytes, ctype: str) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("X-Frame-Options", "DENY")  # no other page may frame it (clickjacking)
        self.send_header("Cross-Origin-Resource-Policy", "same-origin")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, obj, status: int = 200) -> None:
        self._send(status, json.dumps(obj).encode(), "application/json")

    def _error(self, status: int, message: str) -> None:
        self._json({"error": message}, status)

    def _dispatch(self, fn) -> None:
        try:
            self._check_host()
            fn()
        except Refused as e:
            log.warning("refused %s %s: %s", self.command, self.path[:80], e)
            self.close_connection = True
            self._error(e.status, str(e))
        except BadRequest as e:
            self._error(HTTPStatus.BAD_REQUEST, str(e))
        except (ConnectionError, TimeoutError) as e:  # the client went away or stopped sending
            log.debug("%s %s: client gone: %s", self.command, self.path[:80], e)
            self.close_connection = True
        except Exception as e:  # the page shows it; the server keeps running
            log.exception("request %s failed", self.path)
            self._error(HTTPStatus.INTERNAL_SERVER_ERROR, f"{type(e).__name__}: {e}")

    def do_GET(self):
        self._dispatch(self._get)

    def do_HEAD(self):
        self._dispatch(self._get)

    def do_POST(self):
        self._dispatch(self._post)

    # --- checks -------------------------------------------------------------------------

    def _check_host(self) -> None:
        host = self.headers.get("Host")
        if host not in self.server.hosts:
            raise Refused(HTTPStatus.FORBIDDEN, f"Host {host!r} is not this server "
                                                f"(one of {', '.join(sorted(self.server.hosts))})")

    def _check_state_change(self) -> None:
        origin = self.headers.get("Origin")
        if origin is not None and origin not in self.server.origins:
            raise Refused(HTTPStatus.FORBIDDEN, f"Origin {origin!r} is not this server's")
        if self.headers.get("Sec-Fetch-Site") not in (None, "same-origin", "none"):
            raise Refused(HTTPStatus.FORBIDDEN, f"a {self.headers['Sec-Fetch-Site']} request may not change the annotation")
        if not hmac.compare_digest(self.headers.get(TOKEN_HEADER, "").encode(), self.server.token.encode()):
            raise Refused(HTTPStatus.FORBIDDEN, f"the {TOKEN_HEADER} header is missing or wrong (reload the page)")
        ctype = self.headers.get("Content-Type", "").split(";")[0].strip().lower()
        if ctype != "application/json":
            raise Refused(HTTPStatus.UNSUPPORTED_MEDIA_TYPE, f"Content-Type {ctype or 'none'!r}: application/json is expected")

    # --- routes -------------------------------------------------------------------------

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
            return self._send(200, page_html(self.server.token), "text/html; charset=utf-8")
        if name == "session":
            return self._json(self.session.summary())
        frame = self.session.check_frame(unquote(m["frame"]))
        if name == "frame":
            return self._json(self.session.frame_state(frame))
        if name == "hints":
            return self._json(self.session.hints.get(frame, []))
        if name == "color":
            return self._send(200, self.session.color_png(frame), "image/png")
        return self._send(200, self.session.depth_bytes(frame), "application/octet-stream")

    def _post(self):
        path = urlsplit(self.path).path
        if path not in ROUTES_POST:
            return self._error(HTTPStatus.NOT_FOUND, f"not found: {path}")
        self._check_state_change()
        try:
            n = int(self.headers.get("Content-Length", "0"))
        except ValueError:
            raise BadRequest("bad Content-Length") from None
        if not 0 < n <= MAX_BODY:
            self.close_connection = True  # the body is not read
            raise BadRequest(f"a request body of 1 to {MAX_BODY} bytes is expected")
        raw = self.rfile.read(n)
        if len(raw) < n:
            raise ConnectionError(f"the client sent {len(raw)} of {n} bytes")
        body = parse_body(ROUTES_POST[path], raw)
        if isinstance(body, MarkBody):
            return self._json(self.session.mark(body.frame, body.electrode, body.u, body.v))
        if isinstance(body, SkipBody):
            return self._json(self.session.skip(body.frame, body.electrode))
        return self._json(self.session.undo(body.frame))



def make_handler(session: AnnotationSession, request_timeout_s: float = REQUEST_TIMEOUT_S) -> type[AnnotationHandler]:
    """The request handler class of a server for ``session``, each read of a request waiting at most
    ``request_timeout_s``."""
    return type("Handler", (AnnotationHandler,), {"session": session, "timeout": request_timeout_s})


def serve(session: AnnotationSession, port: int = 0, request_timeout_s: float = REQUEST_TIMEOUT_S,
          max_threads: int | None = None) -> AnnotationServer:
    """A server on 127.0.0.1 (``port`` 0: a free one) handling at most ``max_threads`` (default
    :data:`MAX_THREADS`) requests at once; call ``serve_forever`` on it."""
    try:
        return AnnotationServer(int(port), make_handler(session, request_timeout_s), request_timeout_s, max_threads)
    except OSError as e:
        raise ConfigError(f"annotate_ui.port: cannot listen on 127.0.0.1:{port}: {e.strerror}") from None

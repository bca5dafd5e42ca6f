"""The annotation tool: session state, server hygiene, and real Chromium sessions."""

import http.client
import ipaddress
import json
import re
import subprocess
import sys
import threading

import numpy as np
import pandas as pd
import pytest

from eegexp.annotation.server import TOKEN_HEADER, serve
from eegexp.annotation.session import AnnotationSession, BadRequest
from eegexp.core.errors import ArtifactError
from tests.helpers import ROOT

NAMES = ["Fz", "FC1", "FC2", "C3", "Cz", "C4", "CPz", "Pz"]


def truth_uv(capture_dir, frame):
    t = pd.read_csv(capture_dir / "truth" / "electrodes.csv")
    return t[t.frame == frame].set_index("electrode")


def reference_frame(capture_dir):
    """The frame the simulated annotator would pick: every electrode clearly on the depth."""
    from eegexp.capture.sim.annotator import reference_clicks

    return reference_clicks(capture_dir, NAMES, None, 0.0, 0)[0]


@pytest.fixture
def server():
    """Start a server for a session on a free port; returns the server (``server_address``, ``token``);
    stops it afterwards."""
    started = []

    def start(session, **kw):
        srv = serve(session, 0, **kw)
        threading.Thread(target=srv.serve_forever, daemon=True).start()
        started.append(srv)
        return srv

    yield start
    for srv in started:
        srv.shutdown()
        srv.server_close()


def request(srv, method, path, body=None, raw=None, headers=None):
    """A request as the page makes it (the Host http.client sends, the page's token and JSON on a POST);
    ``headers`` replace or, with a None value, remove any of those."""
    c = http.client.HTTPConnection(*srv.server_address, timeout=30)
    data = raw if raw is not None else (json.dumps(body).encode() if body is not None else None)
    h = {"Content-Type": "application/json", TOKEN_HEADER: srv.token} if method == "POST" else {}
    h.update(headers or {})
    c.putrequest(method, path, skip_host="Host" in h)
    for k, v in h.items():
        if v is not None:
            c.putheader(k, v)
    if data is not None:
        c.putheader("Content-Length", str(len(data)))
    c.endheaders(data)
    r = c.getresponse()
    out = r.status, r.read(), r.getheader("Content-Type")
    c.close()
    return out


def test_marks_are_saved_at_once_and_reloaded(study, tmp_path):
    r, _ = study
    cap = r / "capture" / "test"
    out = tmp_path / "manual.csv"
    s = AnnotationSession(cap, out, "manual", NAMES, 3)
    t = truth_uv(cap, 0)
    s.mark(0, "Fz", float(t.loc["Fz", "u"]), float(t.loc["Fz", "v"]))
    s.skip(0, "FC1")
    s.mark(0, "FC2", 100.0, 50.0)
    s.undo(0)  # takes back FC2
    state = s.frame_state(0)
    assert [a["electrode"] for a in state["marks"]] == ["Fz", "FC1"] and state["current"] == "FC2"
    df = pd.read_csv(out)
    assert list(df.columns) == ["frame", "electrode", "u", "v", "x", "y", "z"]
    assert df[["frame", "electrode"]].values.tolist() == [[0, "Fz"]]  # skipped electrodes are not labels
    # 3D through the depth with the label stage's lookup: the electrode's true position, within noise
    assert np.linalg.norm(df.loc[0, ["x", "y", "z"]].to_numpy(float) - t.loc["Fz", ["x", "y", "z"]].to_numpy(float)) < 10
    again = AnnotationSession(cap, out, "manual", NAMES, 3)  # a new server on the same files
    assert again.frame_state(0)["marks"] == state["marks"]
    with pytest.raises(ArtifactError, match="progress of a manual annotation of session 'test'"):
        AnnotationSession(cap, out, "reference", NAMES, 3)


def test_an_existing_annotation_is_continued_not_wiped(study, tmp_path):
    import shutil

    r, _ = study
    cap = r / "capture" / "test"
    out = tmp_path / "manual.csv"
    shutil.copy(r / "annotations" / "manual.csv", out)  # the simulated annotator's file, no progress file
    before = pd.read_csv(out)
    s = AnnotationSession(cap, out, "manual", NAMES, 3)
    assert sum(len(a) for a in s.marks.values()) == len(before)
    s.undo(0)
    assert len(pd.read_csv(out)) == len(before) - 1


def test_bad_values_are_refused_with_a_message(study, tmp_path):
    r, _ = study
    s = AnnotationSession(r / "capture" / "train", tmp_path / "reference.json", "reference", NAMES, 3)
    for args, msg in ((("x", "Fz", 1, 1), "frame 'x' is not a frame number"),
                      ((999, "Fz", 1, 1), "frame 999 is not in session train"),
                      ((0, "T7", 1, 1), "electrode 'T7' is not on the cap"),
                      ((0, "Fz", "1", 1), "u='1' is not a finite number"),
                      ((0, "Fz", float("nan"), 1), "u=nan is not a finite number"),
                      ((0, "Fz", 600.0, 10.0), r"pixel \(600.0, 10.0\) is outside the 512x424 frame")):
        with pytest.raises(BadRequest, match=msg):
            s.mark(*args)
    with pytest.raises(BadRequest, match="needs every electrode"):
        s.skip(0, "Fz")
    s.skip(0, "NAS")  # a fiducial may be skipped
    assert s.frame_state(0)["marks"][-1] == {"electrode": "NAS", "skipped": True}
    # the reference needs 3D: a click on a depth hole (wider than the search) is refused, not stored
    import shutil

    import cv2

    cap = tmp_path / "train"
    shutil.copytree(r / "capture" / "train", cap)
    path = cap / "frames" / "000000_depth.png"
    depth = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    depth[200:220, 250:270] = 0
    cv2.imwrite(str(path), depth)
    s = AnnotationSession(cap, tmp_path / "reference.json", "reference", NAMES, 3)
    with pytest.raises(BadRequest, match=r"no depth within 3 px of the click \(260.0, 210.0\).*reference annotation needs"):
        s.mark(0, "Fz", 260.0, 210.0)
    s.mark(0, "Fz", 260.0, 224.0)  # 4 px below the hole: depth again
    assert not (tmp_path / "reference.json").exists()


def test_server_serves_only_the_session(study, tmp_path, server):
    r, _ = study
    s = AnnotationSession(r / "capture" / "test", tmp_path / "manual.csv", "manual", NAMES, 3)
    addr = server(s)
    assert ipaddress.ip_address(addr.server_address[0]).is_loopback  # never reachable from the network
    status, body, ctype = request(addr, "GET", "/")
    assert status == 200 and b"eegexp annotation" in body and ctype.startswith("text/html")
    status, body, _ = request(addr, "GET", "/api/session")
    info = json.loads(body)
    assert status == 200 and info["mode"] == "manual" and info["electrodes"] == NAMES and len(info["frames"]) == 5
    status, body, ctype = request(addr, "GET", "/frame/0/color.png")
    assert status == 200 and ctype == "image/png" and body[:8] == b"\x89PNG\r\n\x1a\n"
    status, body, _ = request(addr, "GET", "/frame/0/depth.u16")
    assert status == 200 and len(body) == 512 * 424 * 2
    np.testing.assert_array_equal(np.frombuffer(body, "<u2").reshape(424, 512), s.depth(0))
    for path in ("/frame/../../etc/passwd", "/../../../etc/passwd", "/%2e%2e/%2e%2e/etc/passwd", "//etc/passwd",
                 "/etc/passwd", f"/{r / 'capture' / 'test' / 'camera.json'}", "/frame/0/../../camera.json",
                 "http://127.0.0.1/etc/passwd", "/api/../frames.csv"):
        status, body, _ = request(addr, "GET", path)
        # an absolute URL makes http.client send its host (no port) as the Host: refused before routing
        assert status == (403 if path.startswith("http:") else 404) and b"root:" not in body and b"intrinsics" not in body, path
    for path in ("/frame/..%2f..%2fcamera.json/color.png", "/frame/%2e%2e/color.png", "/api/frame/-1"):
        status, body, _ = request(addr, "GET", path)
        assert status == 400 and "error" in json.loads(body), path
    for body, msg in (({"frame": 0, "electrode": "Fz", "u": "a", "v": 2}, "u: input should be a valid number"),
                      ({"frame": 7, "electrode": "Fz", "u": 1, "v": 2}, "frame 7 is not in session test"),
                      ({"frame": 0, "electrode": "../x", "u": 1, "v": 2}, "is not on the cap")):
        status, out, _ = request(addr, "POST", "/api/mark", body)
        assert status == 400 and msg in json.loads(out)["error"]
    for raw, msg in ((b"{not json", "not JSON"), (b"[1, 2]", "JSON object"), (b"x" * 5000, "1 to 4096 bytes"),
                     (b'{"frame": 0}', "electrode: field required")):
        status, out, _ = request(addr, "POST", "/api/mark", raw=raw)
        assert status == 400 and msg in json.loads(out)["error"]
    status, _, _ = request(addr, "POST", "/api/delete", {"frame": 0})
    assert status == 404
    assert not (tmp_path / "manual.csv").exists()  # nothing was marked by any of that


HOSTILE = "http://evil.example"
MARK = {"frame": 0, "electrode": "Fz", "u": 100.0, "v": 50.0}


def test_requests_from_other_web_pages_are_refused(study, tmp_path, server):
    """What a page on another site can send to the local server (DNS rebinding, a cross-site form,
    a fetch without the page's token) is refused before it is looked at; nothing is written."""
    r, _ = study
    s = AnnotationSession(r / "capture" / "test", tmp_path / "manual.csv", "manual", NAMES, 3)
    srv = server(s)
    port = srv.server_address[1]
    # DNS rebinding: evil.example resolved to 127.0.0.1, so the browser sends its name as the Host
    for host in ("evil.example", f"evil.example:{port}", f"127.0.0.1:{port + 1}", "127.0.0.1", None):
        status, body, _ = request(srv, "GET", "/api/session", headers={"Host": host})
        assert status == 403 and b"frames" not in body and "is not this server" in json.loads(body)["error"], host
    status, body, _ = request(srv, "GET", "/", headers={"Host": "evil.example"})
    assert status == 403 and srv.token.encode() not in body  # the token never leaves for another name
    status, body, _ = request(srv, "POST", "/api/mark", MARK, headers={"Host": f"evil.example:{port}"})
    assert status == 403
    # a cross-site form: text/plain, the attacker's Origin, no token
    form = {"Content-Type": "text/plain", "Origin": HOSTILE, TOKEN_HEADER: None}
    for headers, status_, msg in (
            (form, 403, "Origin 'http://evil.example' is not this server's"),
            ({"Origin": HOSTILE}, 403, "is not this server's"),  # even with the token (stolen or guessed)
            ({"Origin": "null"}, 403, "Origin 'null'"),  # a sandboxed frame or a file:// page
            ({"Sec-Fetch-Site": "cross-site"}, 403, "a cross-site request may not change"),
            ({TOKEN_HEADER: None}, 403, f"the {TOKEN_HEADER} header is missing or wrong"),
            ({TOKEN_HEADER: "x" * 43}, 403, "missing or wrong"),
            ({"Content-Type": "text/plain"}, 415, "Content-Type 'text/plain': application/json is expected"),
            ({"Content-Type": "application/x-www-form-urlencoded"}, 415, "application/json is expected")):
        status, body, _ = request(srv, "POST", "/api/mark", MARK, headers=headers)
        assert status == status_ and msg in json.loads(body)["error"], headers
    assert not (tmp_path / "manual.csv").exists()
    # the page's own requests, from either name of the server, go through
    for host in (f"127.0.0.1:{port}", f"localhost:{port}"):
        origin = f"http://{host}"
        status, body, _ = request(srv, "POST", "/api/undo", {"frame": 0},
                                  headers={"Host": host, "Origin": origin, "Sec-Fetch-Site": "same-origin"})
        assert status == 200, body
    status, _, _ = request(srv, "POST", "/api/mark", MARK)
    assert status == 200 and pd.read_csv(tmp_path / "manual.csv")["electrode"].tolist() == ["Fz"]


def test_bodies_are_parsed_strictly(study, tmp_path, server):
    r, _ = study
    s = AnnotationSession(r / "capture" / "test", tmp_path / "manual.csv", "manual", NAMES, 3)
    srv = server(s)
    deep = b'{"frame": ' + b"[" * 2000 + b"]" * 2000 + b', "electrode": "Fz", "u": 1, "v": 2}'
    for raw, msg in ((deep, "not JSON the server accepts: recursion limit exceeded"),
                     (b"[" * 2000 + b"]" * 2000, "recursion limit exceeded"),
                     (b'{"frame": true, "electrode": "Fz", "u": 1, "v": 2}', "frame: input should be a valid integer (got true)"),
                     (b'{"frame": 0, "electrode": "Fz", "u": false, "v": 2}', "u: input should be a valid number (got false)"),
                     (b'{"frame": 0.0, "electrode": "Fz", "u": 1, "v": 2}', "frame: input should be a valid integer"),
                     (b'{"frame": "0", "electrode": "Fz", "u": 1, "v": 2}', "frame: input should be a valid integer"),
                     (b'{"frame": 0, "electrode": "Fz", "u": 1e999, "v": 2}', "u: input should be a finite number"),
                     (b'{"frame": 0, "electrode": ["Fz"], "u": 1, "v": 2}', "electrode: input should be a valid string"),
                     (b'{"frame": 0, "electrode": "Fz", "u": 1, "v": 2, "x": 3}', "x: extra inputs are not permitted")):
        status, body, _ = request(srv, "POST", "/api/mark", raw=raw)
        assert status == 400 and msg in json.loads(body)["error"], raw[:60]
    for frame in (True, 0.0, 1.5, None, [0]):  # the session itself refuses them too (a caller other than the server)
        with pytest.raises(BadRequest, match="is not a frame number"):
            s.check_frame(frame)
    assert s.check_frame("3") == 3 and s.check_frame(np.int64(2)) == 2
    assert not (tmp_path / "manual.csv").exists()


def test_slow_and_vanishing_clients_free_their_threads_quietly(study, tmp_path, server, capfd, caplog):
    """Clients that send half a request are cut off after the read timeout; clients that go away
    mid-request or mid-response leave a line in the debug log, no traceback; the server goes on."""
    import logging
    import socket

    r, _ = study
    s = AnnotationSession(r / "capture" / "test", tmp_path / "manual.csv", "manual", NAMES, 3)
    srv = server(s, request_timeout_s=0.5)
    host, port = srv.server_address
    head = (f"POST /api/mark HTTP/1.1\r\nHost: {host}:{port}\r\nContent-Type: application/json\r\n"
            f"{TOKEN_HEADER}: {srv.token}\r\nContent-Length: 200\r\n\r\n{{\"frame\": 0").encode()
    caplog.set_level(logging.DEBUG, logger="eegexp.annotate_ui")
    slow = []
    for i in range(20):  # half-sent bodies (and, for some, half-sent headers)
        c = socket.create_connection((host, port), timeout=60)
        c.sendall(head if i % 2 else head[:30])
        slow.append(c)
    for c in slow:  # each is closed by the server once its read times out: recv gets the end of the stream
        assert c.recv(1024) == b""
        c.close()
    for _ in range(10):  # clients that go away: mid-body, and right after asking for a large response
        c = socket.create_connection((host, port), timeout=60)
        c.sendall(head)
        c.close()
        c = socket.create_connection((host, port), timeout=60)
        c.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")  # RST on close
        c.sendall(f"GET /frame/0/depth.u16 HTTP/1.1\r\nHost: {host}:{port}\r\n\r\n".encode())
        c.close()
    status, _, _ = request(srv, "POST", "/api/mark", MARK)  # the server goes on
    assert status == 200
    srv.shutdown()  # wait for the handlers to finish before looking at what they printed
    srv.server_close()
    err = capfd.readouterr().err
    assert "Traceback" not in err and "BrokenPipe" not in err and "ConnectionReset" not in err
    assert not [rec for rec in caplog.records if rec.levelno >= logging.WARNING], caplog.text
    assert pd.read_csv(tmp_path / "manual.csv")["electrode"].tolist() == ["Fz"]  # half-sent marks wrote nothing


def test_a_flood_of_clients_is_served_by_at_most_max_threads(study, tmp_path):
    """While ``max_threads`` clients hold every thread (connected, nothing sent), the requests of the
    others wait in the listen backlog: no handler starts for them until a held thread is let go; then all
    are served, and never more than ``max_threads`` at once."""
    import socket

    from eegexp.annotation.server import AnnotationServer, make_handler

    r, _ = study
    s = AnnotationSession(r / "capture" / "test", tmp_path / "manual.csv", "manual", NAMES, 3)
    events, lock = [], threading.Lock()
    both_held = threading.Event()

    class Counting(make_handler(s, 30.0)):
        def handle(self):
            with lock:
                events.append(("start", self.client_address[1]))
                if sum(k == "start" for k, _ in events) == 2:
                    both_held.set()
            try:
                super().handle()
            finally:
                with lock:
                    events.append(("end", self.client_address[1]))

    srv = AnnotationServer(0, Counting, 30.0, max_threads=2)
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    try:
        host, port = srv.server_address
        held = [socket.create_connection((host, port), timeout=60) for _ in range(2)]
        assert both_held.wait(60), "the two silent clients were not taken up"
        held_ports = {c.getsockname()[1] for c in held}
        results = []
        clients = [threading.Thread(target=lambda: results.append(request(srv, "GET", "/api/session")[0]))
                   for _ in range(10)]
        for t in clients:
            t.start()
        for c in held:  # let the threads go: each silent client's handler ends on the closed stream
            c.close()
        for t in clients:
            t.join(120)
        assert results == [200] * 10
    finally:
        srv.shutdown()
        srv.server_close()
    first_other = next(i for i, (k, p) in enumerate(events) if k == "start" and p not in held_ports)
    assert any(k == "end" and p in held_ports for k, p in events[:first_other]), events
    running = peak = 0
    for k, _ in events:
        running += 1 if k == "start" else -1
        peak = max(peak, running)
    assert peak == 2, events


def _click(page, u, v):
    """Click the pixel (u, v) of the frame as a person would: through the canvas's own scale."""
    c = page.locator("canvas")
    box = c.bounding_box()
    d = c.evaluate("c => ({...c.dataset})")
    s, ox, oy = float(d["scale"]), float(d["ox"]), float(d["oy"])
    page.mouse.click(box["x"] + ox + (u + 0.5) * s, box["y"] + oy + (v + 0.5) * s)


def _wait_current(page, name):
    page.wait_for_function(f"document.querySelector('canvas').dataset.current === {json.dumps(name)}")


def test_reference_annotation_in_a_browser_is_accepted_by_the_label_stage(study, tmp_path, server, browser):
    from eegexp.config.composition import compose
    from eegexp.stages.labels import labels

    r, base = study
    cap = r / "capture" / "train"
    out = tmp_path / "annotations" / "reference.json"
    s = AnnotationSession(cap, out, "reference", NAMES, 3)
    host, port = server(s).server_address
    frame = reference_frame(cap)
    t = truth_uv(cap, frame)
    page = browser.new_page(viewport={"width": 1200, "height": 800})
    page.goto(f"http://{host}:{port}/")
    page.wait_for_selector("canvas[data-frame]")
    page.locator(f"#frames button[data-frame='{frame}']").click()
    page.wait_for_function(f"document.querySelector('canvas').dataset.frame === '{frame}'")
    _click(page, 400.0, 5.0)  # a wrong first click (far from the head) ...
    _wait_current(page, "FC1")
    page.keyboard.press("u")  # ... taken back
    _wait_current(page, "Fz")
    for i, name in enumerate(NAMES):
        _click(page, float(t.loc[name, "u"]), float(t.loc[name, "v"]))
        _wait_current(page, NAMES[i + 1] if i + 1 < len(NAMES) else "NAS")
    assert out.exists()  # complete once every electrode is marked; the fiducials are optional
    page.keyboard.press("s")  # the nasion is not in view
    _wait_current(page, "LPA")
    _click(page, float(t.loc["Cz", "u"]) + 6, float(t.loc["Cz", "v"]))  # stands in for LPA (any point with depth)
    _wait_current(page, "RPA")
    page.keyboard.press("s")
    _wait_current(page, "")
    page.reload()  # a closed tab or a restarted page loses nothing
    page.wait_for_selector("canvas[data-frame]")
    assert page.locator("canvas").get_attribute("data-frame") == str(frame)
    assert page.locator("canvas").get_attribute("data-current") == ""
    assert page.locator(f"#frames button[data-frame='{frame}']").get_attribute("class").startswith("done")
    page.close()
    ref = json.loads(out.read_text())
    assert ref["frame"] == frame and [e["name"] for e in ref["electrodes"]] == NAMES
    assert [f["name"] for f in ref["fiducials"]] == ["LPA"] and ref["fiducials"][0]["z"] > 0
    for e in ref["electrodes"]:  # the clicks landed on the pixels asked for (mouse positions are whole px)
        assert abs(e["u"] - t.loc[e["name"], "u"]) < 0.6 and abs(e["v"] - t.loc[e["name"], "v"]) < 0.6
    # the label stage takes the tool's file as it takes the simulated annotator's; the fiducials it labels
    # by default must all be there (one was marked), else it says which to mark
    cfg = compose(base + ["session=train", f"labels.reference={out}", f"out_dir={tmp_path / 'labels'}"])
    with pytest.raises(ArtifactError, match=r"no fiducial\(s\) \['NAS', 'RPA'\]; mark them with the annotation tool"):
        labels(cfg, progress=False)
    labels(compose(base + ["session=train", f"labels.reference={out}", f"out_dir={tmp_path / 'labels'}",
                           "labels.fiducials=false"]), progress=False)
    lab = pd.read_parquet(tmp_path / "labels" / "train.parquet")
    truth = pd.read_csv(cap / "truth" / "electrodes.csv")
    m = lab.merge(truth[["frame", "electrode", "u", "v"]], on=["frame", "electrode"], suffixes=("", "_true"))
    m = m[m["visible"]]
    assert len(m) > 20 and np.hypot(m.u - m.u_true, m.v - m.v_true).mean() < 3.0


def test_manual_labels_in_a_browser(study, tmp_path, server, browser):
    r, _ = study
    cap = r / "capture" / "test"
    out = tmp_path / "manual.csv"
    s = AnnotationSession(cap, out, "manual", NAMES, 3)
    host, port = server(s).server_address
    t = truth_uv(cap, 0)
    page = browser.new_page(viewport={"width": 1200, "height": 800})
    page.goto(f"http://{host}:{port}/")
    page.wait_for_selector("canvas[data-frame='0']")
    _click(page, float(t.loc["Fz", "u"]), float(t.loc["Fz", "v"]))
    _wait_current(page, "FC1")
    page.keyboard.press("s")  # FC1: not visible
    _wait_current(page, "FC2")
    _click(page, float(t.loc["FC2", "u"]), float(t.loc["FC2", "v"]))
    _wait_current(page, "C3")
    page.keyboard.press("n")
    page.wait_for_selector("canvas[data-frame='1']")
    page.reload()
    page.wait_for_selector("canvas[data-frame='0']")  # back at the first frame not done
    assert page.locator("canvas").get_attribute("data-current") == "C3"
    page.close()
    df = pd.read_csv(out)
    assert df["electrode"].tolist() == ["Fz", "FC2"] and (df["frame"] == 0).all()
    for e in ("Fz", "FC2"):
        row = df[df.electrode == e].iloc[0]
        assert abs(row.u - t.loc[e, "u"]) < 0.6 and abs(row.v - t.loc[e, "v"]) < 0.6


def test_command_line_starts_the_server_for_a_session(study, tmp_path):
    import shutil

    r, _ = study
    cap = tmp_path / "E" / "capture" / "test"
    shutil.copytree(r / "capture" / "test", cap)
    p = subprocess.Popen([sys.executable, "-m", "eegexp.cli", "annotate-ui", str(cap)], cwd=ROOT,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        lines = []
        for line in p.stdout:
            lines.append(line)
            m = re.search(r"open http://127\.0\.0\.1:(\d+)/", line)
            if m:
                break
        assert m, "".join(lines)
        c = http.client.HTTPConnection("127.0.0.1", int(m[1]), timeout=30)
        c.request("GET", "/api/session")
        body = c.getresponse().read()
        c.close()
        info = json.loads(body)
        assert info["mode"] == "manual" and info["output"] == str(tmp_path / "E" / "annotations" / "manual.csv")
    finally:
        p.terminate()
        p.wait(10)
    bad = subprocess.run([sys.executable, "-m", "eegexp.cli", "annotate-ui", str(tmp_path / "nowhere")], cwd=ROOT,
                         capture_output=True, text=True)
    assert bad.returncode == 1
    assert bad.stderr.strip().splitlines()[-1].startswith("eegexp annotate-ui: error: annotate_ui.capture_dir:")



def test_fiducials_in_a_browser_each_in_a_frame_of_its_own(study, tmp_path, server, browser):
    """The fiducials mode's page asks for NAS, LPA and RPA only; `s` passes one that this frame does not show,
    `n` goes on to the next frame, where the one marked already is not asked again; fiducials.json has each
    in the frame it was marked in. (The study's sessions show the ears in almost no frame: a point with
    depth near Cz stands in for each.)"""
    from eegexp.artifacts.annotations import read_fiducial_marks

    r, _ = study
    cap = r / "capture" / "train"
    out = tmp_path / "annotations" / "fiducials.json"
    s = AnnotationSession(cap, out, "fiducials", NAMES, 3)
    host, port = server(s).server_address
    first, second = s.frames[0], s.frames[1]
    page = browser.new_page(viewport={"width": 1200, "height": 800})
    page.goto(f"http://{host}:{port}/")
    page.wait_for_selector("canvas[data-frame]")
    assert page.locator("#what").inner_text().startswith("Fiducials of session")
    assert page.locator("#electrodes li").all_inner_texts() == ["NAS", "LPA", "RPA"]
    assert page.locator("canvas").get_attribute("data-frame") == str(first)
    _wait_current(page, "NAS")
    t0, t1 = truth_uv(cap, first), truth_uv(cap, second)
    _click(page, float(t0.loc["Cz", "u"]), float(t0.loc["Cz", "v"]))
    _wait_current(page, "LPA")
    page.keyboard.press("s")  # not in this frame
    _wait_current(page, "RPA")
    page.keyboard.press("s")
    _wait_current(page, "")
    page.keyboard.press("n")
    page.wait_for_function(f"document.querySelector('canvas').dataset.frame === '{second}'")
    _wait_current(page, "LPA")  # NAS is marked, in the first frame
    _click(page, float(t1.loc["C3", "u"]), float(t1.loc["C3", "v"]))
    _wait_current(page, "RPA")
    assert not out.exists()
    _click(page, float(t1.loc["C4", "u"]), float(t1.loc["C4", "v"]))
    _wait_current(page, "")
    page.close()
    marks = read_fiducial_marks(out)
    assert {n: [f for f, _ in m] for n, m in marks.items()} == {"NAS": [first], "LPA": [second], "RPA": [second]}


def test_the_fiducials_mode_asks_for_each_fiducial_in_as_many_frames_as_set(study, tmp_path):
    """annotate_ui.fiducial_views=2: a mark in another frame is one more, not a move; a fiducial stays asked
    for until it has its two marks; fiducials.json is written once each has one and again with each further
    mark, and a restarted session has them all. (Points with depth near Cz stand in for the fiducials.)"""
    from eegexp.artifacts.annotations import read_fiducial_marks

    r, _ = study
    cap = r / "capture" / "train"
    out = tmp_path / "fiducials.json"
    s = AnnotationSession(cap, out, "fiducials", NAMES, 3, views=2)
    assert s.summary()["views"] == 2
    f0, f1, f2 = s.frames[:3]
    for name, at in (("NAS", "Cz"), ("LPA", "C3"), ("RPA", "C4")):
        t = truth_uv(cap, f0).loc[at]
        s.mark(f0, name, float(t.u), float(t.v))
    assert {n: [f for f, _ in m] for n, m in read_fiducial_marks(out).items()} == {"NAS": [f0], "LPA": [f0], "RPA": [f0]}
    assert s.frame_state(f1)["current"] == "NAS"  # each has one mark of two
    t = truth_uv(cap, f1).loc["Cz"]
    s.mark(f1, "NAS", float(t.u), float(t.v))
    s.mark(f1, "NAS", float(t.u) + 1.0, float(t.v))  # marked again in the same frame: moved there
    assert s.frame_state(f1)["current"] == "LPA"
    s.skip(f1, "LPA")
    assert s.frame_state(f2)["current"] == "LPA"  # NAS has its two
    s = AnnotationSession(cap, out, "fiducials", NAMES, 3, views=2)  # the server restarted
    marks = read_fiducial_marks(out)
    assert {n: [f for f, _ in m] for n, m in marks.items()} == {"NAS": [f0, f1], "LPA": [f0], "RPA": [f0]}
    assert s.frame_state(f2)["current"] == "LPA" and s._mark(f1, "NAS")["u"] == round(float(t.u) + 1.0, 2)

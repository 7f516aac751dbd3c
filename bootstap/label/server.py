"""The labeling page's server: Flask, one local address, frames by clip and frame index from memory.

    GET    /                                     the page (static/index.html; app.js, draw.js, style.css under /static/)
    GET    /api/session                          clips, counts, where the set is written
    GET    /api/clips/C                          clip C: size, frames, points (state, keyframes, track, visibility)
    GET    /api/clips/C/frames/T.jpg             frame T of clip C (JPEG, encoded once, kept)
    POST   /api/clips/C/points                   {"t", "x", "y"}: a new point, tracked both ways from frame t
    POST   /api/clips/C/points/P/keyframe        {"t", "x", "y"}: a correction, re-tracked between keyframes
    POST   /api/clips/C/points/P/visibility      {"t", "visible"}: occluded from here (false) / visible again (true)
    POST   /api/clips/C/points/P/accept          {"accepted"}: accept (or take back)
    DELETE /api/clips/C/points/P                 delete a point
    POST   /api/clips/C/undo                     undo the clip's last edit
    POST   /api/export                           write SET.pkl and SET.json now

Edits answer with the clip's points. Nothing is served by a path from the request: the page files are a
fixed table and frames come from memory by index, so no request reaches another file. A clip,
frame or point that does not exist is a 404, a malformed request a 400, each JSON ``{"error": message}``;
an unexpected failure is a 500 with its one-line message (logged with its traceback), never a page.
"""

from __future__ import annotations

import logging
import math
import socket
import threading
from importlib import resources
from typing import Any, Callable

import cv2
import numpy as np
from flask import Flask, Response, jsonify, request
from werkzeug.exceptions import HTTPException

from bootstap.label.session import EditError, Missing, Session

log = logging.getLogger(__name__)

PAGE_FILES = {"index.html": "text/html; charset=utf-8", "app.js": "text/javascript; charset=utf-8",
              "draw.js": "text/javascript; charset=utf-8", "style.css": "text/css; charset=utf-8"}
JPEG_QUALITY = 95


class BadRequest(ValueError):
    pass


def page_files() -> dict[str, bytes]:
    root = resources.files("bootstap.label") / "static"
    return {name: (root / name).read_bytes() for name in PAGE_FILES}


def _json_body(*keys: str) -> dict[str, Any]:
    body = request.get_json(silent=True)
    if not isinstance(body, dict):
        raise BadRequest("the body must be a JSON object")
    missing = [k for k in keys if k not in body]
    if missing:
        raise BadRequest(f"missing field(s) {', '.join(missing)}")
    return body


def _int(body: dict[str, Any], key: str) -> int:
    v = body[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not float(v).is_integer():
        raise BadRequest(f"{key} must be an integer frame index, got {v!r}")
    return int(v)


def _float(body: dict[str, Any], key: str) -> float:
    v = body[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise BadRequest(f"{key} must be a finite number, got {v!r}")
    return float(v)


def _bool(body: dict[str, Any], key: str) -> bool:
    if not isinstance(body[key], bool):
        raise BadRequest(f"{key} must be true or false, got {body[key]!r}")
    return body[key]


def create_app(session: Session, export: Callable[[], dict[str, Any]]) -> Flask:
    """The page's app over ``session``; ``export()`` writes the set and returns what it wrote."""
    app = Flask(__name__, static_folder=None)  # no folder serving: the page files are a fixed table
    app.config["MAX_CONTENT_LENGTH"] = 1 << 16
    files = page_files()
    jpegs: dict[tuple[int, int], bytes] = {}
    jpeg_lock = threading.Lock()

    def clip_view(c: int) -> dict[str, Any]:
        clip = session.clip(c)
        with session.lock:
            pts = [p.to_json() for p in session.points[c].values()]
            undo = len(session.undo_stack[c])
        h, w = clip.size_hw
        return {"index": c, "name": clip.name, "frames": len(clip.frames), "width": w, "height": h,
                "points": pts, "undo": undo, "counts": session.counts()}

    def page(name: str) -> Response:
        return Response(files[name], mimetype=PAGE_FILES[name], headers={"Cache-Control": "no-store"})

    @app.get("/")
    def index() -> Response:
        return page("index.html")

    @app.get("/static/<name>")
    def static_file(name: str) -> Response:
        if name not in files or name == "index.html":
            return jsonify(error=f"no page file {name!r}"), 404
        return page(name)

    @app.get("/api/session")
    def session_view() -> Any:
        return jsonify(clips=[{"index": c, "name": k.name, "frames": len(k.frames), "width": k.size_hw[1],
                               "height": k.size_hw[0]} for c, k in enumerate(session.clips)],
                       counts=session.counts(), input=session.provenance.get("input"),
                       topic=session.provenance.get("topic"), sidecar=str(session.path))

    @app.get("/api/clips/<int:c>")
    def clip_get(c: int) -> Any:
        return jsonify(clip_view(c))

    @app.get("/api/clips/<int:c>/frames/<int:t>.jpg")
    def frame(c: int, t: int) -> Response:
        clip = session.clip(c)
        if not 0 <= t < len(clip.frames):
            raise Missing(f"no frame {t} in clip {c} (frames 0-{len(clip.frames) - 1})")
        with jpeg_lock:
            data = jpegs.get((c, t))
            if data is None:
                ok, buf = cv2.imencode(".jpg", cv2.cvtColor(clip.frames[t], cv2.COLOR_RGB2BGR),
                                       [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
                data = jpegs[(c, t)] = np.asarray(buf).tobytes()
        return Response(data, mimetype="image/jpeg", headers={"Cache-Control": "no-store"})

    @app.post("/api/clips/<int:c>/points")
    def point_add(c: int) -> Any:
        b = _json_body("t", "x", "y")
        p = session.add(c, _int(b, "t"), _float(b, "x"), _float(b, "y"))
        return jsonify({**clip_view(c), "id": p.id})

    @app.post("/api/clips/<int:c>/points/<int:pid>/keyframe")
    def point_keyframe(c: int, pid: int) -> Any:
        b = _json_body("t", "x", "y")
        session.correct(c, pid, _int(b, "t"), _float(b, "x"), _float(b, "y"))
        return jsonify({**clip_view(c), "id": pid})

    @app.post("/api/clips/<int:c>/points/<int:pid>/visibility")
    def point_visibility(c: int, pid: int) -> Any:
        b = _json_body("t", "visible")
        session.set_visible(c, pid, _int(b, "t"), _bool(b, "visible"))
        return jsonify({**clip_view(c), "id": pid})

    @app.post("/api/clips/<int:c>/points/<int:pid>/accept")
    def point_accept(c: int, pid: int) -> Any:
        b = _json_body("accepted")
        session.accept(c, pid, _bool(b, "accepted"))
        return jsonify({**clip_view(c), "id": pid})

    @app.delete("/api/clips/<int:c>/points/<int:pid>")
    def point_delete(c: int, pid: int) -> Any:
        session.delete(c, pid)
        return jsonify({**clip_view(c), "id": pid})

    @app.post("/api/clips/<int:c>/undo")
    def undo(c: int) -> Any:
        pid = session.undo(c)
        return jsonify({**clip_view(c), "id": pid})

    @app.post("/api/export")
    def export_now() -> Any:
        return jsonify(export())

    @app.errorhandler(Missing)
    def not_found(e: Missing) -> Any:
        return jsonify(error=str(e)), 404

    @app.errorhandler(BadRequest)
    @app.errorhandler(EditError)
    def bad_request(e: ValueError) -> Any:
        return jsonify(error=str(e)), 400

    @app.errorhandler(HTTPException)
    def http_error(e: HTTPException) -> Any:
        return jsonify(error=f"{e.name}: {request.method} {request.path}" if e.code in (404, 405) else e.description), e.code

    @app.errorhandler(Exception)
    def failed(e: Exception) -> Any:
        log.exception("%s %s failed", request.method, request.path)
        return jsonify(error=f"{type(e).__name__}: {e}".splitlines()[0]), 500

    return app


def listen(host: str, port: int) -> socket.socket:
    """A listening socket on (host, port); OSError (errno EADDRINUSE for a port in use) when it cannot be had.
    Bound here, not by werkzeug, whose bind failure prints and exits the process."""
    info = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
    sock = socket.socket(info[0], socket.SOCK_STREAM)
    try:
        sock.bind(info[4])
        sock.listen(64)
    except OSError:
        sock.close()
        raise
    return sock


def serve(app: Flask, sock: socket.socket, host: str) -> None:
    """Answer requests on ``sock`` until KeyboardInterrupt / SystemExit (several at once: threads)."""
    from werkzeug.serving import make_server

    logging.getLogger("werkzeug").setLevel(logging.WARNING)  # no line per request
    server = make_server(host, sock.getsockname()[1], app, threaded=True, fd=sock.fileno())
    try:
        server.serve_forever()
    finally:
        server.server_close()


def address(sock: socket.socket, host: str) -> str:
    port = sock.getsockname()[1]
    shown = f"[{host}]" if ":" in host else host
    return f"http://{shown}:{port}/"


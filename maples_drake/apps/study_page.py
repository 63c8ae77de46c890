"""The study runner's web page: the Meshcat scene with a study panel, served by one small server.

:class:`StudyServer` serves, on one address (``127.0.0.1`` by default):

- ``/``: Meshcat's own page (fetched from the Meshcat server, which listens on localhost only)
  with the study panel (:data:`PANEL`) added: the instructions, the trial's progress, the
  questionnaire, and the Continue / Start / give-up controls; every key and gamepad input of
  live teleop works in it unchanged (it *is* Meshcat's page);
- ``/study/state`` (GET): the screen to show, as JSON (the panel polls it);
- ``/study/action`` (POST): what the participant did (``continue``, ``give_up``, ``answers``);
- everything else, the WebSocket included, passed through to the Meshcat server, so the page is
  one origin and Meshcat is never exposed on the network itself.

With a token (required by the runner whenever the address is not the loopback), every request
must carry it, as ``?token=…`` in the URL or in the cookie the first page sets: a request
without it gets ``403`` and drives nothing, reads nothing (the Meshcat pass-through included).
"""

from __future__ import annotations

import hmac
import http.client
import json
import queue
import select
import socket
import threading
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import parse_qs, urlsplit

COOKIE = "maples_study_token"

PANEL = r"""
<div id="study-panel" data-screen="connecting">
  <div id="study-title">Study</div>
  <div id="study-progress"></div>
  <div id="study-text"></div>
  <div id="study-form"></div>
  <div id="study-buttons"></div>
</div>
<style>
  #study-panel { position: fixed; left: 12px; top: 12px; width: 340px; max-height: 92vh;
    overflow-y: auto; background: rgba(255,255,255,0.94); border-radius: 8px; padding: 12px 14px;
    font: 15px/1.4 system-ui, sans-serif; box-shadow: 0 2px 10px rgba(0,0,0,0.25); z-index: 10; }
  #study-title { font-weight: 700; font-size: 18px; margin-bottom: 4px; }
  #study-progress { color: #555; margin-bottom: 8px; }
  #study-text { white-space: pre-wrap; margin-bottom: 10px; }
  #study-panel button { font-size: 15px; padding: 6px 14px; margin-right: 6px; }
  .study-item { margin: 8px 0 12px; }
  .study-item input[type=range] { width: 100%; }
  .study-item .anchors { display: flex; justify-content: space-between; color: #666; font-size: 12px; }
  .study-item.missing { outline: 2px solid #d33; }
  .study-likert label { margin-right: 6px; }
</style>
<script>
(function() {
  const panel = document.getElementById("study-panel");
  let version = -1, screen = {kind: "connecting"};
  function post(body) {
    return fetch("study/action", {method: "POST", headers: {"Content-Type": "application/json"},
                                  body: JSON.stringify(body), credentials: "same-origin"});
  }
  function button(label, action) {
    const b = document.createElement("button");
    b.textContent = label; b.id = "study-" + action;
    b.onclick = () => { b.disabled = true; post({action: action, version: version}); };
    document.getElementById("study-buttons").appendChild(b);
  }
  function questionnaire(s) {
    const form = document.getElementById("study-form");
    for (const q of s.items) {
      const div = document.createElement("div");
      div.className = "study-item"; div.dataset.item = q.id;
      const label = document.createElement("div"); label.textContent = q.text;
      div.appendChild(label);
      if (q.kind === "tlx") {
        const input = document.createElement("input");
        input.type = "range"; input.min = 0; input.max = 100; input.step = 5; input.value = 50;
        input.name = q.id; input.dataset.touched = "";
        input.addEventListener("input", () => { input.dataset.touched = "1"; div.classList.remove("missing"); });
        input.addEventListener("change", () => { input.dataset.touched = "1"; div.classList.remove("missing"); });
        div.appendChild(input);
        const a = document.createElement("div"); a.className = "anchors";
        a.innerHTML = "<span>" + q.anchors[0] + "</span><span>" + q.anchors[1] + "</span>";
        div.appendChild(a);
      } else {
        const row = document.createElement("div"); row.className = "study-likert";
        row.appendChild(document.createTextNode(q.anchors[0] + " "));
        for (let v = 1; v <= q.points; v++) {
          const l = document.createElement("label");
          const r = document.createElement("input");
          r.type = "radio"; r.name = q.id; r.value = v;
          r.addEventListener("change", () => div.classList.remove("missing"));
          l.appendChild(r); l.appendChild(document.createTextNode(v)); row.appendChild(l);
        }
        row.appendChild(document.createTextNode(" " + q.anchors[1]));
        div.appendChild(row);
      }
      form.appendChild(div);
    }
    const b = document.createElement("button");
    b.textContent = "Submit"; b.id = "study-submit";
    b.onclick = () => {
      const answers = {}; let missing = 0;
      for (const q of s.items) {
        const div = form.querySelector('[data-item="' + q.id + '"]');
        if (q.kind === "tlx") {
          const input = div.querySelector("input");
          if (!input.dataset.touched) { div.classList.add("missing"); missing++; }
          else answers[q.id] = Number(input.value);
        } else {
          const r = div.querySelector("input:checked");
          if (!r) { div.classList.add("missing"); missing++; } else answers[q.id] = Number(r.value);
        }
      }
      if (missing) { document.getElementById("study-progress").textContent = "Please answer every question (" + missing + " left)."; return; }
      b.disabled = true;
      post({action: "answers", version: version, block: s.block, answers: answers});
    };
    document.getElementById("study-buttons").appendChild(b);
  }
  function render(s) {
    screen = s;
    panel.dataset.screen = s.kind;
    panel.dataset.version = s.version;
    panel.dataset.target = s.target ? s.target.join(",") : "";
    panel.dataset.home = s.home ? s.home.join(",") : "";
    panel.dataset.keyStep = s.key_step || "";
    document.getElementById("study-title").textContent = s.title || "";
    document.getElementById("study-progress").textContent = s.progress || "";
    document.getElementById("study-text").textContent = s.text || "";
    document.getElementById("study-form").innerHTML = "";
    document.getElementById("study-buttons").innerHTML = "";
    if (s.kind === "questionnaire") questionnaire(s);
    if (s.button) button(s.button, "continue");
    if (s.kind === "trial") button("Give up [" + s.give_up_label + "]", "give_up");
  }
  function tick() {
    fetch("study/state", {credentials: "same-origin"}).then(r => r.json()).then(s => {
      if (s.version !== version) { version = s.version; render(s); }
      else if (s.kind === "trial" || s.kind === "break") {
        document.getElementById("study-progress").textContent = s.progress || "";
        if (s.kind === "break" && s.button && !document.getElementById("study-continue")) button(s.button, "continue");
      }
    }).catch(() => {}).finally(() => setTimeout(tick, 200));
  }
  document.addEventListener("keydown", (e) => {
    if (e.target && (e.target.tagName === "INPUT" && e.target.type !== "range")) return;
    if (e.code === "Enter" && screen.button && document.getElementById("study-continue")) {
      document.getElementById("study-continue").click();
    } else if (screen.kind === "trial" && e.code === screen.give_up_key) {
      post({action: "give_up", version: version});
    }
  });
  tick();
})();
</script>
"""


class StudyState:
    """What the page shows and what the participant did, shared by the server's threads and the
    runner: :meth:`show` replaces the screen (a new version), :meth:`update` changes it in place
    (progress text), :meth:`wait_action` takes the next action for the current version."""

    def __init__(self):
        self._lock = threading.Lock()
        self._screen: dict = {"kind": "connecting", "version": 0}
        self._actions: queue.Queue = queue.Queue()
        self.served_version = 0
        """The version of the last screen the page fetched."""

    def show(self, screen: dict) -> int:
        with self._lock:
            version = self._screen["version"] + 1
            self._screen = dict(screen, version=version)
            return version

    def update(self, **fields) -> None:
        with self._lock:
            self._screen.update(fields)

    def screen(self) -> dict:
        with self._lock:
            return dict(self._screen)

    def post(self, action: dict) -> None:
        self._actions.put(action)

    def next_action(self, timeout: float) -> dict | None:
        """The next action posted for the screen shown now (older ones are dropped), or None."""
        try:
            action = self._actions.get(timeout=timeout)
        except queue.Empty:
            return None
        if action.get("version") != self.screen()["version"]:
            return None
        return action


class StudyServer(ThreadingHTTPServer):
    """The study page's server (module docstring); ``serve_forever`` in a thread."""

    daemon_threads = True

    def __init__(self, host: str, port: int, *, meshcat_port: int, token: str | None):
        self.meshcat_port = meshcat_port
        self.token = token
        self.state = StudyState()
        super().__init__((host, port), _Handler)

    def url(self) -> str:
        host, port = self.server_address[:2]
        shown = f"[{host}]" if ":" in host else host
        return f"http://{shown}:{port}/" + (f"?token={self.token}" if self.token else "")


class _Handler(BaseHTTPRequestHandler):
    server: StudyServer
    protocol_version = "HTTP/1.1"

    def log_message(self, format, *args):  # quiet: the runner prints the progress
        pass

    def _authorized(self) -> tuple[bool, bool]:
        """(authorized, token came in the URL)."""
        token = self.server.token
        if token is None:
            return True, False
        query = parse_qs(urlsplit(self.path).query).get("token", [""])[0]
        if query and hmac.compare_digest(query, token):
            return True, True
        for part in self.headers.get("Cookie", "").split(";"):
            name, _, value = part.strip().partition("=")
            if name == COOKIE and hmac.compare_digest(value, token):
                return True, False
        return False, False

    def _send(self, code: int, body: bytes, content_type: str, headers: dict | None = None):
        self.send_response(code)
        self.send_header("Content-Type", content_type)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        for name, value in (headers or {}).items():
            self.send_header(name, value)
        self.end_headers()
        self.wfile.write(body)

    def _forbidden(self):
        self._send(403, b"forbidden: this study page needs its token\n", "text/plain")

    def do_GET(self):
        ok, in_url = self._authorized()
        if not ok:
            return self._forbidden()
        path = urlsplit(self.path).path
        if self.headers.get("Upgrade", "").lower() == "websocket":
            return self._tunnel()
        if path == "/study/state":
            screen = self.server.state.screen()
            self.server.state.served_version = screen["version"]
            body = json.dumps(screen).encode()
            return self._send(200, body, "application/json")
        if path in ("/", "/index.html", "/meshcat.html"):
            status, _, page = self._fetch("/")
            page = page.decode().replace("</body>", PANEL + "</body>", 1).encode()
            cookie = {}
            if in_url:
                cookie["Set-Cookie"] = (
                    f"{COOKIE}={self.server.token}; Path=/; HttpOnly; SameSite=Strict"
                )
            return self._send(status, page, "text/html; charset=utf-8", cookie)
        status, content_type, body = self._fetch(self.path)
        return self._send(status, body, content_type)

    def do_POST(self):
        ok, _ = self._authorized()
        if not ok:
            return self._forbidden()
        length = int(self.headers.get("Content-Length") or 0)
        body = self.rfile.read(min(length, 1 << 20))
        if urlsplit(self.path).path != "/study/action":
            return self._send(404, b"not found\n", "text/plain")
        try:
            action = json.loads(body)
        except json.JSONDecodeError:
            return self._send(400, b"not JSON\n", "text/plain")
        if not isinstance(action, dict):
            return self._send(400, b"not an object\n", "text/plain")
        self.server.state.post(action)
        return self._send(200, b"{}", "application/json")

    def _fetch(self, path: str) -> tuple[int, str, bytes]:
        """GET ``path`` (query dropped) from the Meshcat server."""
        connection = http.client.HTTPConnection("localhost", self.server.meshcat_port, timeout=10)
        try:
            connection.request("GET", urlsplit(path).path or "/")
            response = connection.getresponse()
            return (
                response.status,
                response.getheader("Content-Type", "application/octet-stream"),
                response.read(),
            )
        finally:
            connection.close()

    def _tunnel(self):
        """Passes a WebSocket through to the Meshcat server, bytes both ways until one closes."""
        upstream = socket.create_connection(("localhost", self.server.meshcat_port), timeout=10)
        upstream.settimeout(None)
        lines = ["GET / HTTP/1.1", f"Host: localhost:{self.server.meshcat_port}"]
        for name, value in self.headers.items():
            if name.lower() not in ("host", "cookie", "origin"):
                lines.append(f"{name}: {value}")
        upstream.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
        client = self.connection
        client.settimeout(None)
        try:
            while True:
                readable, _, _ = select.select([client, upstream], [], [], 60.0)
                if not readable:
                    continue
                for source in readable:
                    data = source.recv(65536)
                    if not data:
                        return
                    (upstream if source is client else client).sendall(data)
        except OSError:
            return
        finally:
            upstream.close()
            self.close_connection = True

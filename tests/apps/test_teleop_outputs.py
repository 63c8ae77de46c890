"""``teleop --foxglove`` and ``teleop --mcap`` (maples_drake.apps.teleop_outputs): a WebSocket
client on localhost sees the channels and schemas of episode.mcap and receives a live message;
the session's episode.mcap, read back with mcap's reader, has every control step once."""

import base64
import json
import os
import socket
import struct
import threading
import time

import numpy as np
import pytest
import yaml

from maples_drake.apps.cli import main
from tests.model.test_episode_mcap import read_mcap
from tests.support import PICK

pytest.importorskip("foxglove")

EXPECTED = {  # topic: schema name, as docs/formats.md lists them (no gripper in the scene)
    "/operator/pose": "foxglove.PoseInFrame",
    "/reference/pose": "foxglove.PoseInFrame",
    "/tool/pose": "foxglove.PoseInFrame",
    "/tf": "foxglove.FrameTransform",
    "/command": "maples.Command",
    "/goal_weight": "maples.GoalWeight",
    "/goals": "foxglove.SceneUpdate",
    "/obstacles": "foxglove.SceneUpdate",
    "/safety": "maples.SafetyInterventions",
}
PERIOD = 0.02  # PICK's control period, s


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class WebSocketClient:
    """A minimal RFC 6455 client speaking Foxglove's WebSocket protocol (foxglove.sdk.v1)."""

    def __init__(self, port: int, deadline: float) -> None:
        while True:  # the server starts once teleop has built its diagram
            try:
                self.sock = socket.create_connection(("127.0.0.1", port), timeout=2.0)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.05)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall(
            (
                f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                "Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n"
            ).encode()
        )
        response = b""
        while b"\r\n\r\n" not in response:
            response += self._exactly(1)
        self.status = response.split(b"\r\n", 1)[0]

    def _exactly(self, n: int) -> bytes:
        data = b""
        while len(data) < n:
            chunk = self.sock.recv(n - len(data))
            if not chunk:
                raise EOFError
            data += chunk
        return data

    def receive(self) -> tuple[int, bytes]:
        """(opcode, payload) of the next frame (1 text, 2 binary)."""
        head = self._exactly(2)
        size = head[1] & 0x7F
        if size == 126:
            size = struct.unpack(">H", self._exactly(2))[0]
        elif size == 127:
            size = struct.unpack(">Q", self._exactly(8))[0]
        return head[0] & 0x0F, self._exactly(size)

    def send_json(self, value) -> None:
        data, mask = json.dumps(value).encode(), os.urandom(4)
        assert len(data) < 126
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(data))
        self.sock.sendall(bytes([0x81, 0x80 | len(data)]) + mask + masked)


def listening_addresses(port: int) -> set[str]:
    """The local addresses of the TCP sockets listening on ``port`` (from /proc/net/tcp)."""
    found = set()
    for line in open("/proc/net/tcp").read().splitlines()[1:]:
        local, state = line.split()[1], line.split()[3]
        address, hex_port = local.split(":")
        if int(hex_port, 16) == port and state == "0A":  # LISTEN
            found.add(socket.inet_ntoa(struct.pack("<I", int(address, 16))))
    return found


def test_the_live_stream_and_the_sessions_mcap(tmp_path):
    data = yaml.safe_load(PICK.read_text())
    data.setdefault("constraints", {})["ellipsoids"] = [
        {"center": [0.3, 0.3, 0.2], "radii": [0.05, 0.05, 0.05]}
    ]
    scenario = tmp_path / "s.yaml"
    scenario.write_text(yaml.safe_dump(data))
    port, mcap = free_port(), tmp_path / "session.mcap"
    seen = {"advertised": {}, "schemas": {}}

    def client() -> None:
        try:
            ws = WebSocketClient(port, deadline=time.monotonic() + 60.0)
            seen["status"] = ws.status
            seen["addresses"] = listening_addresses(port)
            channels = {}
            end = time.monotonic() + 30.0
            while set(EXPECTED) - set(channels) and time.monotonic() < end:
                opcode, payload = ws.receive()
                message = json.loads(payload) if opcode == 1 else {}
                if message.get("op") == "serverInfo":
                    seen["server"] = message
                if message.get("op") == "advertise":
                    channels.update({c["topic"]: c for c in message["channels"]})
                    seen["advertised"] = {t: c["schemaName"] for t, c in channels.items()}
            seen["advertised"] = {t: c["schemaName"] for t, c in channels.items()}
            seen["schemas"] = {t: (c["encoding"], c["schemaEncoding"]) for t, c in channels.items()}
            seen["tool_schema"] = json.loads(channels["/tool/pose"]["schema"])
            ws.send_json(
                {
                    "op": "subscribe",
                    "subscriptions": [{"id": 3, "channelId": channels["/tool/pose"]["id"]}],
                }
            )
            while "message" not in seen:
                opcode, payload = ws.receive()
                if opcode == 2 and payload[0] == 1:  # messageData
                    subscription, log_time = struct.unpack("<IQ", payload[1:13])
                    seen.update(subscription=subscription, log_time=log_time, now=time.time_ns())
                    seen["message"] = json.loads(payload[13:])
            ws.sock.close()
        except Exception as error:  # reported by the main thread
            seen["error"] = repr(error)

    thread = threading.Thread(target=client, daemon=True)
    thread.start()
    args = ["teleop", str(scenario), "--duration", "3", "--mcap", str(mcap)]
    assert main([*args, "--foxglove", "--foxglove-port", str(port)]) == 0
    thread.join(timeout=30.0)
    assert not thread.is_alive() and "error" not in seen, (seen.get("error"), seen["advertised"])

    assert seen["status"].startswith(b"HTTP/1.1 101")
    assert seen["addresses"] == {"127.0.0.1"}  # loopback only
    assert seen["advertised"] == EXPECTED
    assert set(seen["schemas"].values()) == {("json", "jsonschema")}
    assert seen["tool_schema"]["title"] == "foxglove.PoseInFrame"
    assert set(seen["tool_schema"]["properties"]) == {"timestamp", "frame_id", "pose"}
    message = seen["message"]
    assert seen["subscription"] == 3 and message["frame_id"] == "world"
    stamp = message["timestamp"]["sec"] * 10**9 + message["timestamp"]["nsec"]
    assert stamp == seen["log_time"]
    assert abs(seen["now"] - stamp) < 30e9  # wall-clock time, as live Foxglove expects
    position = [message["pose"]["position"][k] for k in "xyz"]
    np.testing.assert_allclose(position, [0.45, 0.0, 0.3], atol=0.02)  # untouched: at home

    # The session's file: every control step once, although drained chunk by chunk.
    messages, schemas = read_mcap(mcap)
    assert {topic: schema[0] for topic, schema in schemas.items()} == EXPECTED
    times = np.array([ns for ns, _ in messages["/tool/pose"]])
    assert times[0] == 0 and len(times) >= 3.0 / PERIOD
    np.testing.assert_allclose(np.diff(times), PERIOD * 1e9, atol=1.0)
    for topic in ("/operator/pose", "/command", "/goal_weight", "/safety"):
        np.testing.assert_array_equal([ns for ns, _ in messages[topic]], times)
    tool0 = [m for _, m in messages["/tf"] if m["child_frame_id"] == "tool0"]
    np.testing.assert_allclose(
        [[m["translation"][k] for k in "xyz"] for m in tool0],
        [[m["pose"]["position"][k] for k in "xyz"] for _, m in messages["/tool/pose"]],
        atol=1e-12,
    )  # forward kinematics of the logged joints against the tool sensor


def test_bad_outputs_fail_before_the_session(tmp_path, capsys):
    missing = tmp_path / "no_such_folder" / "session.mcap"
    assert main(["teleop", str(PICK), "--duration", "0.1", "--mcap", str(missing)]) == 2
    assert "--mcap" in capsys.readouterr().err and not missing.parent.exists()
    args = ["teleop", str(PICK), "--duration", "0.1", "--foxglove", "--foxglove-port", "70000"]
    assert main(args) == 2
    assert "--foxglove-port" in capsys.readouterr().err

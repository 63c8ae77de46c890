"""The study page's server: with a token, a request without it gets 403 and neither reads the
screen nor posts an action nor reaches Meshcat; with it (URL or cookie) it does."""

import http.client
import json
import threading

import pytest

from maples_drake.apps.study import is_loopback
from maples_drake.apps.study_page import COOKIE, StudyServer


@pytest.fixture
def server():
    from pydrake.geometry import Meshcat, MeshcatParams

    meshcat = Meshcat(MeshcatParams(host="localhost"))
    dut = StudyServer("127.0.0.1", 0, meshcat_port=meshcat.port(), token="s3cret")
    threading.Thread(target=dut.serve_forever, daemon=True).start()
    yield dut
    dut.shutdown()
    dut.server_close()


def request(server, method, path, *, body=None, headers=None):
    connection = http.client.HTTPConnection(*server.server_address[:2], timeout=10)
    connection.request(method, path, body=body, headers=headers or {})
    response = connection.getresponse()
    return response.status, dict(response.getheaders()), response.read()


def test_without_the_token_nothing_is_read_or_driven(server):
    server.state.show({"kind": "instructions", "text": "secret instructions"})
    for path in ("/", "/study/state", "/favicon.ico", "/?token=wrong"):
        status, _, body = request(server, "GET", path)
        assert status == 403 and b"secret" not in body and b"meshcat" not in body.lower()
    status, _, _ = request(server, "GET", "/", headers={"Upgrade": "websocket"})
    assert status == 403
    status, _, _ = request(
        server, "POST", "/study/action", body=json.dumps({"action": "continue", "version": 1})
    )
    assert status == 403
    assert server.state.next_action(timeout=0.2) is None


def test_with_the_token_the_page_and_actions_work(server):
    version = server.state.show({"kind": "instructions", "text": "hello"})
    status, headers, body = request(server, "GET", "/?token=s3cret")
    assert status == 200 and b'id="study-panel"' in body and b"MeshCat.Viewer" in body
    assert (
        headers["Set-Cookie"].startswith(f"{COOKIE}=s3cret;")
        and "HttpOnly" in headers["Set-Cookie"]
    )
    cookie = {"Cookie": f"{COOKIE}=s3cret"}
    status, _, body = request(server, "GET", "/study/state", headers=cookie)
    assert status == 200 and json.loads(body)["text"] == "hello"
    action = {"action": "continue", "version": version}
    status, _, _ = request(server, "POST", "/study/action", body=json.dumps(action), headers=cookie)
    assert status == 200
    assert server.state.next_action(timeout=2.0) == action


def test_loopback_addresses():
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.20")

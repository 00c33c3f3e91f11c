"""The live view (`swarmlight view`, started by `swarmlight up`): its pure core; then, with `up --sim --robots 4`
running as real processes, a real browser (Debian's chromium through chromedriver) watching and steering it, bad
input to its API, its token rule, and its Foxglove server read by a client not written here (@foxglove/ws-protocol
under node)."""
from __future__ import annotations

import asyncio
import http.client
import json
import re
import socket
import subprocess
import time

import pytest
from selenium.webdriver.common.by import By

from services.view.core import BadRequest, ViewCore
from swarmlight import link
from swarmlight.foxglove import RING_RGB

from browser import chromium
from conftest import ROOT, Procs, free_port, wait_until

FOX_CLIENT = ROOT / "tools" / "foxglove-client"


# ---------------------------------------------------------------------------------------------- the core
def _core() -> ViewCore:
    core = ViewCore({"link": {"layout": "motion8"}})
    core.step("swarm/protocol/status", {"stamp_ns": 10**9, "robots": [
        {"robot": 0, "status": "idle", "link_state": "idle", "stale": False},
        {"robot": 5, "status": "lost", "link_state": "idle", "stale": True}]})
    return core


def test_core_table_plots_and_commands():
    core = _core()
    core.step("swarm/app/command", {"stamp_ns": 10**9, "commands": [
        {"robot": 0, "left": 3, "right": 3, "duration_ms": 300, "layout": "motion8", "request_id": "m0"}]})
    for ev, t in (("queued", 1.0), ("sent", 1.1), ("checksum", 1.3), ("acked", 1.45)):
        core.step("swarm/protocol/link", {"stamp_ns": int(t * 1e9), "robot": 0, "command_id": "m0", "event": ev,
                                          "attempt": 1})
    assert core.table() == [{"id": 0, "status": "idle", "link_state": "idle", "sent": 1, "streamed": 0, "acked": 1,
                             "retried": 0, "failed": 0, "last_command": {"left": 3, "right": 3, "ms": 300},
                             "latency_s": pytest.approx(0.45), "clearance": None}]   # robot 5 is stale: not shown
    p = core.plots()
    assert sum(p["rate_bps"]) == link.get_layout("motion8").data_bits and len(p["rate_bps"]) == 60
    assert p["latency"] == [[0.0, 0.45]]
    core.step("swarm/detect/markers", {"stamp_ns": 70 * 10**9, "width": 64, "height": 48, "markers": [
        {"id": 0, "corners": [[0, 0], [4, 0], [4, 4], [0, 4]], "centre": [2, 2], "led": {"rgb": [0, 255, 0],
                                                                                         "colour": "green"}}]})
    assert core.plots()["latency"] == [] and sum(core.plots()["rate_bps"]) == 0     # a minute later: gone
    core.step("swarm/protocol/link", {"stamp_ns": 72 * 10**9, "robot": 0, "command_id": "m9", "event": "acked"})
    core.step("swarm/protocol/status", {"stamp_ns": 10**9, "robots": []})     # a replay started over
    assert core.plots()["now_s"] == 1.0 and sum(core.plots()["rate_bps"]) == 0
    ov = core.overlay()
    assert ov["markers"][0]["link_state"] == "acked" and ov["markers"][0]["led"]["colour"] == "green"

    topic, msg = core.command({"robot": 0, "left": -2, "right": -2, "ms": 800}, "v1", 5)
    assert topic == "swarm/app/command" and msg["commands"] == [
        {"robot": 0, "left": -2, "right": -2, "duration_ms": 800, "layout": "motion8", "request_id": "v1"}]
    core.step("swarm/protocol/link", {"stamp_ns": 71 * 10**9, "robot": 0, "command_id": "v1", "event": "failed",
                                      "attempt": 3, "reason": "no checksum colour"})
    assert core.outcomes["v1"]["event"] == "failed"


def test_core_clearance_by_the_truth_else_by_the_camera():
    cfg = {"link": {"layout": "motion8"}, "robot_types": {"swarmbot": {"body_radius": 2.0, "tag_size_m": 0.05}}}
    assert ViewCore(cfg).clearance is None            # no truth and no arena frame: nothing to go on (not detect's
    #                                                   pose: the camera's frame, not the floor's)
    # the arena frame: 1 px = 1 mm, the floor 1 x 1 m; a body of 0.1 m radius (0.2 m across)
    frame = {"homography": [[0.001, 0, 0], [0, 0.001, 0], [0, 0, 1]], "floor_m": [0.0, 0.0, 1.0, 1.0]}
    core = ViewCore({**cfg, "view": {"arena_frame": frame}})

    def tag(i, x, y):               # a 20 px tag centred at (x, y) px, its top edge up
        return {"id": i, "corners": [[x - 10, y - 10], [x + 10, y - 10], [x + 10, y + 10], [x - 10, y + 10]],
                "centre": [x, y], "pose": {"x_m": 9.0, "y_m": 9.0, "heading_rad": 0.0}}
    core.step("swarm/detect/markers", {"stamp_ns": 1, "markers": [tag(0, 300, 500), tag(1, 450, 500),
                                                                   tag(2, 950, 500)]})
    c = core.plots()["clearance"]
    assert c["source"] == "camera" and c["least_robot_distance_m"] == pytest.approx(0.15) and c["collisions"] == 1
    assert c["least_edge_distance_m"] == pytest.approx(0.05) and c["edge_violations"] == 1
    assert core.robot(1).clearance == {"robot_m": pytest.approx(0.15), "edge_m": pytest.approx(0.45)}
    truth = {"stamp_ns": 2, "floor_m": [1.0, 1.0], "body_radius_m": 0.05, "collisions": [], "off_floor": [2],
             "robots": [{"id": 0, "x_m": 0.3, "y_m": 0.5}, {"id": 1, "x_m": 0.6, "y_m": 0.5},
                        {"id": 2, "x_m": 0.97, "y_m": 0.5}]}
    core.step("swarm/arena/truth", truth)
    core.step("swarm/detect/markers", {"stamp_ns": 3, "markers": [tag(0, 300, 500), tag(1, 310, 500)]})   # no longer
    c = core.plots()["clearance"]
    assert c["source"] == "truth" and c["diameter_m"] == pytest.approx(0.1) and c["collisions"] == 0
    assert c["least_robot_distance_m"] == pytest.approx(0.3) and c["least_edge_distance_m"] == pytest.approx(0.03)
    assert c["edge_violations"] == 1                   # the truth's own count, started over by it
    assert core.robot(2).clearance == {"robot_m": pytest.approx(0.37), "edge_m": pytest.approx(0.03)}


@pytest.mark.parametrize("body, why", [
    ({"robot": 5, "left": 1, "right": 1, "ms": 100}, "unknown robot 5"),
    ({"robot": 0, "left": 8, "right": 8, "ms": 100}, "OutOfRange"),
    ({"robot": 0, "left": 3, "right": 5, "ms": 300}, "NotExpressible"),
    ({"robot": 0, "left": 3, "right": 3, "ms": 350}, "OutOfRange"),
    ({"robot": 0, "left": 3, "right": 3}, "missing ms"),
    ({"robot": "0", "left": 3, "right": 3, "ms": 300}, "robot must be an integer"),
    ([1, 2], "JSON object"),
])
def test_core_refuses_what_packet_encode_refuses(body, why):
    core = _core()
    with pytest.raises(BadRequest, match=why) as e:
        core.command(body, "x", 0)
    if why in ("OutOfRange", "NotExpressible"):        # the very error `swarmlight packet encode` names
        with pytest.raises(link.CommandError) as enc:
            link.encode(link.Command(body["left"], body["right"], body["ms"]), "motion8")
        assert str(e.value) == f"{type(enc.value).__name__}: {enc.value}"
    assert "x" not in core.outcomes


# ---------------------------------------------------------------------------------------------- a live system
@pytest.fixture(scope="module")
def live(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("view")
    ps = Procs(tmp)
    ep, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    up = ps.swarmlight("up", "--robots", "4", "--seed", "3", "--listen", ep, "--no-record", "--view-port", str(port),
                       "--logs", str(tmp / "logs"))
    try:
        wait_until(lambda: "up: live view at" in ps.output(up) or up.poll() is not None, 120, 0.2, "up")
        assert f"up: live view at http://127.0.0.1:{port}/" in ps.output(up), ps.output(up)
        yield {"procs": ps, "up": up, "endpoint": ep, "port": port, "url": f"http://127.0.0.1:{port}/", "tmp": tmp}
    finally:
        ps.close()


def api(port: int, method: str, path: str, body=None, host: str = "127.0.0.1", headers=None):
    c = http.client.HTTPConnection(host, port, timeout=10)
    c.request(method, path, body=body, headers=headers or {})
    r = c.getresponse()
    data = r.read()
    c.close()
    return r.status, json.loads(data) if data else None


def robots(port: int) -> list[dict]:
    return api(port, "GET", "/api/robots")[1]


FOUR = {0, 1, 2, 3}        # the robots of `up --robots 4` (a false tag between them may come and go as well)


def ids(rows: list[dict]) -> set[int]:
    return {r["id"] for r in rows}


@pytest.mark.integration
def test_a_browser_watches_and_steers(live):
    port = live["port"]
    wait_until(lambda: ids(robots(port)) >= FOUR, 120, 0.5, "four robots in the table")
    d = chromium(live["tmp"], "--window-size=1400,1000")
    try:
        d.get(live["url"])
        wait_until(lambda: d.execute_script("return window.viewStats.drawn") >= 2, 60, 0.2, "the camera drawn")
        assert d.execute_script("return [camera.width, camera.height]") == [640, 480]
        # the rings' legend: every link state with its ring's colour and its words (the README's list)
        keys = d.find_elements(By.CSS_SELECTOR, "#legend .key")
        legend = {k.get_attribute("data-state"): (k.text.strip(), [int(v) for v in re.findall(r"\d+", k.find_element(
            By.CSS_SELECTOR, ".dot").value_of_css_property("background-color"))[:3]]) for k in keys}
        assert list(legend) == list(RING_RGB), legend
        for state, (_, rgb) in legend.items():
            assert rgb == [int(v * 255 + 0.5) for v in RING_RGB[state]], (state, rgb)     # as the page's Math.round
        assert [w for w, _ in legend.values()] == ["idle", "sending", "awaiting the checksum colour", "ACK sent",
                                                   "retry", "acked", "failed", "setpoints streamed"], legend
        wait_until(lambda: {int(tr.get_attribute("data-id")) for tr in
                            d.find_elements(By.CSS_SELECTOR, "#robots tbody tr")} >= FOUR, 10, 0.2, "four rows")
        # the clearance: each robot's nearest robot and edge now, the session's least and its episodes, by the truth
        wait_until(lambda: "by the truth" in d.find_element(By.ID, "clearance").text, 10, 0.2, "the clearance")
        assert re.match(r"least distance between robots 0\.\d{3} m \(diameter 0\.192\), to an edge 0\.\d{3} m; "
                        r"\d+ collisions, \d+ edge violations", d.find_element(By.ID, "clearance").text)
        assert 0.19 < float(d.find_element(By.CSS_SELECTOR, "tr[data-id='0'] .near").text) < 2.0
        assert 0.09 < float(d.find_element(By.CSS_SELECTOR, "tr[data-id='0'] .edge").text) < 1.0
        shot = "return document.getElementById('camera').toDataURL()"
        before = d.execute_script(shot)
        time.sleep(2)
        assert d.execute_script(shot) != before, "the camera canvas did not change in two seconds"

        # a command the layout cannot carry: the page shows packet encode's named error; nothing is sent
        acked0 = {r["id"]: r["acked"] for r in robots(port)}[0]
        d.find_element(By.CSS_SELECTOR, "#robots tbody tr[data-id='0']").click()
        for k, v in (("left", 3), ("right", 5), ("ms", 300)):
            el = d.find_element(By.ID, k)
            el.clear()
            el.send_keys(str(v))
        d.find_element(By.ID, "send").click()
        wait_until(lambda: "NotExpressible" in d.find_element(By.ID, "result").text, 10, 0.1, "the named error")
        d.find_element(By.ID, "right").clear()
        d.find_element(By.ID, "right").send_keys("3")
        d.find_element(By.ID, "send").click()
        wait_until(lambda: "acked after" in d.find_element(By.ID, "result").text, 120, 0.2, "the command acked")
        assert re.match(r"robot 0: acked after \d+ tr", d.find_element(By.ID, "result").text)
        wait_until(lambda: int(d.find_element(By.CSS_SELECTOR, "tr[data-id='0'] .acked").text) > acked0, 5, 0.2,
                   "robot 0's acked count to grow")
        stats = d.execute_script("return window.viewStats")
        assert stats["repeated"] == 0 and stats["drawn"] >= 3, stats         # no picture drawn twice
    finally:
        d.quit()


def stats(port: int) -> dict:
    return api(port, "GET", "/api/stats")[1]


def no_frames_in(port: int) -> bool:
    n = stats(port)["frames_in"]
    time.sleep(1.0)
    return stats(port)["frames_in"] == n


def pictures(port: int, n: int) -> list[tuple[dict, bytes]]:
    """N pictures pulled as the page pulls them: {"after": seq} -> one message, the JSON's length, JSON, JPEG."""
    import aiohttp

    async def pull():
        out, after = [], 0
        async with aiohttp.ClientSession() as s, s.ws_connect(f"http://127.0.0.1:{port}/ws") as ws:
            while len(out) < n:
                await ws.send_json({"after": after})
                m = await asyncio.wait_for(ws.receive_bytes(), 30)
                k = int.from_bytes(m[:4], "big")
                meta = json.loads(m[4:4 + k])
                out.append((meta, m[4 + k:]))
                after = meta["seq"]
        return out
    return asyncio.run(pull())


@pytest.mark.integration
def test_camera_frames_are_taken_only_while_a_page_watches(live):
    port = live["port"]
    wait_until(lambda: ids(robots(port)) >= FOUR, 120, 0.5, "four robots")
    # no page (the browser test's is gone): no camera frame comes in
    wait_until(lambda: no_frames_in(port), 15, 0.1, "camera frames to stop coming in with no page connected")
    idle = stats(port)["frames_in"]
    got = pictures(port, 5)
    seqs = [meta["seq"] for meta, _ in got]
    assert seqs == sorted(set(seqs)), seqs                                  # each newer than the last, none twice
    for meta, jpeg in got:
        assert jpeg[:2] == b"\xff\xd8" and jpeg[-2:] == b"\xff\xd9"       # the camera's JPEG, whole
        assert (meta["width"], meta["height"]) == (640, 480) and "projector" in meta
    assert any(meta["overlay"] and ids(meta["overlay"]["markers"]) >= FOUR for meta, _ in got)
    assert stats(port)["frames_in"] >= idle + 3        # (the first picture may be the one held from before)
    wait_until(lambda: no_frames_in(port), 15, 0.1, "camera frames to stop coming in once the page is gone")


@pytest.mark.integration
def test_bad_api_input_is_refused_and_costs_nothing(live):
    port = live["port"]
    wait_until(lambda: ids(robots(port)) >= FOUR, 120, 0.5, "four robots")
    cases = [(b'{"robot": 99, "left": 1, "right": 1, "ms": 100}', 400, "unknown robot 99"),
             (b'{"robot": 0, "left": 9, "right": 1, "ms": 100}', 400, "OutOfRange"),
             (b'{"robot": 0, "left": 2, "right": 1, "ms": 100}', 400, "NotExpressible"),
             (b'{"robot": 0, "left": ', 400, "malformed JSON"),
             (b'\xff\xfe', 400, "malformed JSON"),
             (b'{"robot": 0}', 400, "missing left, right, ms"),
             (b"x" * 10000, 413, "request body over")]
    for body, status, why in cases:
        got, res = api(port, "POST", "/api/command", body)
        assert got == status and res["ok"] is False and why in res["error"], (body[:40], got, res)
    c = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    for i in range(1000):
        body, status, _ = cases[i % len(cases)]
        c.request("POST", "/api/command", body=body)
        r = c.getresponse()
        r.read()
        assert r.status == status
        if r.getheader("Connection", "").lower() == "close":
            c.close()
            c = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    c.close()
    assert live["up"].poll() is None
    assert ids(robots(port)) >= FOUR                                   # the view still serves
    assert "view died" not in live["procs"].output(live["up"])


@pytest.mark.integration
def test_token_rule_and_foxglove_live(live):
    ps = live["procs"]
    host = "127.0.0.2"                 # not this machine's own address to the view: the page needs a token
    # port 0: each server binds a free port itself and the view says which (a port picked here could be taken
    # by another test's process before the view binds it)
    view = ps.swarmlight("view", "--host", host, "--port", "0", "--foxglove", "--foxglove-port", "0",
                         "--connect", live["endpoint"], "--no-multicast", name="view2")
    said = r"view: http://127\.0\.0\.2:(\d+)/\?token=(\S+)\n.*view: foxglove ws://127\.0\.0\.2:(\d+)/"
    m = wait_until(lambda: view.poll() is None and re.search(said, ps.output(view), re.S), 60, 0.2,
                   "the view's addresses and token")
    port, token, fport = int(m.group(1)), m.group(2), int(m.group(3))
    for headers, why in (({}, "a token is needed"), ({"Authorization": "Bearer nope"}, "wrong token")):
        status, res = api(port, "GET", "/api/robots", host=host, headers=headers)
        assert status == 401 and why in res["error"]
        status, res = api(port, "POST", "/api/command", b'{"robot": 0, "left": 1, "right": 1, "ms": 100}', host,
                          headers)
        assert status == 401
    wait_until(lambda: ids(api(port, "GET", f"/api/robots?token={token}", host=host)[1]) >= FOUR, 90, 0.5, "robots")
    assert api(port, "GET", "/api/robots", host=host, headers={"Authorization": f"Bearer {token}"})[0] == 200

    topics = ["/camera", "/camera/annotations", "/robots/scene", "/robots/table"]
    out = subprocess.run(["node", str(FOX_CLIENT / "client.js"), f"ws://{host}:{fport}", "40", *topics], cwd=FOX_CLIENT,
                         capture_output=True, text=True, timeout=60)
    lines = [json.loads(x) for x in out.stdout.splitlines() if x.startswith("{")]
    assert lines and lines[0].get("protocol") == "foxglove.sdk.v1", out.stdout[:500] + out.stderr
    got = {}
    for x in lines[1:]:
        got.setdefault(x["topic"], []).append(x)
    assert set(topics) <= set(got), (set(got), out.stderr)
    img = got["/camera"][0]
    assert img["schema"] == "foxglove.CompressedImage" and img["message"]["format"] == "jpeg"
    ann = got["/camera/annotations"][-1]["message"]
    assert ann["points"] and len(ann["points"][0]["points"]) == 4 and {c["metadata"][0]["key"] for c in
                                                                      ann["circles"]} >= {"link_state"}
    assert ids(got["/robots/table"][-1]["message"]["robots"]) >= FOUR
    assert len(got["/camera"]) >= 3


def test_a_foxglove_port_taken_is_a_named_error(procs, endpoint):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        view = procs.swarmlight("view", "--port", "0", "--foxglove", "--foxglove-port", str(taken.getsockname()[1]),
                                "--connect", endpoint, "--no-multicast", name="view")
        assert view.wait(60) == 1
    out = procs.output(view)
    assert "cannot serve Foxglove on 127.0.0.1:" in out and "Traceback" not in out, out


# ---------------------------------------------------------------------------------------------- a secured bus
from test_security import client, keys, router  # noqa: E402,F401  (the secured router and its keys)


@pytest.mark.integration
def test_on_a_secured_bus_the_view_sends_commands_as_itself(keys, router, procs):  # noqa: F811
    endpoint, _ = router
    port = free_port()
    view = procs.swarmlight("view", "--port", str(port), "--mode", "client", "--connect", endpoint,
                            "--no-multicast", "--secure", str(keys), name="view")
    protocol = client(keys, "protocol", endpoint)
    got: list[dict] = []
    protocol.subscribe("swarm/app/command", lambda t, m: got.append(m))
    try:
        status = {"stamp_ns": 1, "robots": [{"robot": 0, "status": "idle", "link_state": "idle", "stale": False}]}
        wait_until(lambda: view.poll() is None and protocol.put("swarm/protocol/status", status) and
                   _robots_or_none(port), 60, 0.3, "the view to see robot 0 " + procs.output(view))
        status_code, res = api(port, "POST", "/api/command", b'{"robot": 0, "left": 2, "right": 2, "ms": 200}')
        assert status_code == 200 and res["ok"], res
        wait_until(lambda: got, 10, 0.1, "the view's command at protocol")
        assert got[0]["source"] == "view" and got[0]["commands"][0]["request_id"] == res["request_id"]
    finally:
        protocol.close()


def _robots_or_none(port: int):
    try:
        return robots(port)
    except OSError:
        return None

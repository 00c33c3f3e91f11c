"""The Foxglove messages (swarmlight/foxglove.py) against Foxglove's own JSON Schemas, those of npm's
@foxglove/schemas 2.x (`make node-deps` installs it into tools/foxglove-client/node_modules): every message of a
real export and every message the live Foxglove server logs validates, and the schemas both declare
(schemas/foxglove/, `make foxglove-schemas`) are the package's."""
from __future__ import annotations

import functools
import json
import subprocess
import threading

import cv2
import jsonschema
import pytest
from mcap.reader import make_reader

from swarmlight.frames import encode_frame, jpeg_frame
from services.detect.core import DetectCore
from swarmlight import config as configmod
from swarmlight import foxglove as fx
from swarmlight import messages
from swarmlight.calibration import embed_camera_calibration
from swarmlight.commands.recordings import export_foxglove
from swarmlight.recording import RecordingWriter

from conftest import ROOT, SHARED_DATA

FOX_CLIENT = ROOT / "tools" / "foxglove-client"
PACKAGE = FOX_CLIENT / "node_modules" / "@foxglove" / "schemas"
SRC = SHARED_DATA / "srcImg.jpg"
FRAMES = 6                       # camera frames in the session, 1/30 s apart
PERIOD_NS = 33_333_333


@functools.cache
def package_schemas() -> dict[str, dict]:
    """Our Foxglove schemas (foxglove.NAME under NAME) as the npm package ships them: it has no .json files, so
    tools/foxglove-client/schemas.js prints its `@foxglove/schemas/jsonschema` export's."""
    out = subprocess.run(["node", "schemas.js", *fx.SCHEMAS], cwd=FOX_CLIENT, capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def package_schema(name: str) -> dict:
    return package_schemas()[name]


def validate_all(msgs: list[tuple[str, dict]]) -> dict[str, int]:
    """Each (schema name, message) against the package's schema of that name; the count of each validated."""
    validators, counts = {}, {}
    for name, msg in msgs:
        short = name.removeprefix("foxglove.")
        if short not in validators:
            schema = package_schema(short)
            validators[short] = jsonschema.validators.validator_for(schema)(schema)
        errors = [f"{'/'.join(map(str, e.absolute_path))}: {e.message}" for e in validators[short].iter_errors(msg)]
        assert not errors, f"{name}: {errors[:5]}"
        counts[name] = counts.get(name, 0) + 1
    return counts


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """A short recording from the authors' real frame: the camera's JPEG passed on as it came (capture of an MJPG
    camera) and as raw bgr8 pixels by turns, and the detections DetectCore makes of each (8 tags with pose, LED
    and spot). Returns (path, [(topic, message)] in the order recorded)."""
    cfg = embed_camera_calibration(configmod.load())
    jpeg = SRC.read_bytes()
    img = cv2.imread(str(SRC), cv2.IMREAD_COLOR)
    detect = DetectCore(cfg)
    path = tmp_path_factory.mktemp("foxglove") / "session.mcap"
    w = RecordingWriter(str(path))
    out = []
    for k in range(FRAMES):
        t = 1_000_000_000 + k * PERIOD_NS
        frame = jpeg_frame(jpeg, t, k) if k % 2 == 0 else encode_frame(img, t, k, "bgr8")
        frame = {**frame, "seq": k, "source": "capture"}
        [(topic, det)] = detect.step("swarm/capture/frame", frame)
        det = {**det, "seq": k, "source": "detect"}
        for i, (tp, m) in enumerate((("swarm/capture/frame", frame), (topic, det))):
            w.write(tp, messages.pack(m), t + 1000 * (i + 1), m["stamp_ns"], k)
            out.append((tp, m))
    w.close()
    return path, out


def test_the_authors_frame_gives_robots_with_poses(session):
    _, msgs = session
    dets = [m for t, m in msgs if t == "swarm/detect/markers"]
    assert len(dets) == FRAMES
    assert all(len(d["markers"]) == 8 and all(mk["pose"] and mk["led"] and mk["spot"] for mk in d["markers"])
               for d in dets)


def test_every_exported_foxglove_message_is_valid_by_the_package(session, tmp_path):
    src, _ = session
    out = tmp_path / "fox.mcap"
    export_foxglove(str(src), str(out))
    msgs, declared = [], {}
    with open(out, "rb") as f:
        for schema, _channel, message in make_reader(f).iter_messages():
            if schema.name.startswith("foxglove."):
                msgs.append((schema.name, json.loads(message.data)))
                declared[schema.name] = json.loads(schema.data)
    counts = validate_all(msgs)
    assert counts == {"foxglove.CompressedImage": FRAMES, "foxglove.ImageAnnotations": FRAMES,
                      "foxglove.SceneUpdate": FRAMES}
    assert {m["format"] for n, m in msgs if n == "foxglove.CompressedImage"} == {"jpeg", "png"}
    assert all(len(m["entities"]) == 8 for n, m in msgs if n == "foxglove.SceneUpdate")
    # the schema each channel declares (what Foxglove shows and checks against) is the package's own
    assert declared == {n: package_schema(n.removeprefix("foxglove.")) for n in declared}


def test_every_message_the_live_foxglove_server_logs_is_valid_by_the_package(session, tmp_path):
    """The live view's Foxglove path as `swarmlight view --foxglove` wires it (services/view/__main__.py): the
    camera frames into Frames, the detections and a protocol status through ViewCore, FoxgloveLive logging its
    channels; foxglove-sdk's own MCAP sink takes what the server would send a subscriber."""
    import foxglove

    from services.view.core import DETECTIONS, FRAME, STATUS, ViewCore
    from services.view.foxglove_live import FoxgloveLive
    from services.view.frames import Frames

    _, msgs = session
    core, lock, frames = ViewCore({"link": {}}), threading.Lock(), Frames()
    sink = tmp_path / "live.mcap"
    with foxglove.open_mcap(str(sink)):
        fox = FoxgloveLive("127.0.0.1", 0, frames, core, lock)
        try:
            frames.on_new = fox.picture
            ids = [mk["id"] for mk in msgs[1][1]["markers"]]
            states = ("idle", "sending", "awaiting_checksum", "ack_sent", "retry")
            status = {"stamp_ns": msgs[0][1]["stamp_ns"], "seq": 0, "source": "protocol",
                      "robots": [{"robot": r, "status": "idle", "link_state": states[i % len(states)],
                                  "stale": False} for i, r in enumerate(ids)]}
            for topic, msg in [(STATUS, status), *msgs]:
                if topic == FRAME:
                    frames.frame(msg)
                    continue
                with lock:
                    core.step(topic, msg)
                    overlay = core.overlay() if topic == DETECTIONS else None
                if overlay is not None:
                    frames.detections(msg["stamp_ns"], overlay)
                fox.message(topic, msg)
        finally:
            fox.stop()
    logged = []
    with open(sink, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if schema is not None and schema.name.startswith("foxglove."):
                logged.append((schema.name, json.loads(message.data)))
    counts = validate_all(logged)
    assert counts == {"foxglove.CompressedImage": FRAMES, "foxglove.ImageAnnotations": FRAMES,
                      "foxglove.SceneUpdate": FRAMES}, counts
    rings = {c["metadata"][0]["value"] for n, m in logged if n == "foxglove.ImageAnnotations" for c in m["circles"]
             if c["metadata"][0]["key"] == "link_state"}
    assert rings == set(states)


def test_the_package_schema_rejects_an_entity_without_every_primitive_list():
    """What export wrote before: an entity with only the primitives it draws. The package's schema requires
    every list, so the checks above can fail."""
    entity = fx.scene_update({"stamp_ns": 0, "markers": [
        {"id": 1, "pose": {"x_m": 0.1, "y_m": 0.2, "heading_rad": 0.3}}]})["entities"][0]
    schema = package_schema("SceneUpdate")
    jsonschema.validate({"deletions": [], "entities": [entity]}, schema)
    for key in ("spheres", "cylinders", "lines", "triangles", "models"):
        bare = {k: v for k, v in entity.items() if k != key}
        with pytest.raises(jsonschema.ValidationError, match=key):
            jsonschema.validate({"deletions": [], "entities": [bare]}, schema)


def test_the_repos_foxglove_schemas_are_the_packages():
    assert json.loads((PACKAGE / "package.json").read_text())["version"].startswith("2.")
    for name in fx.SCHEMAS:
        assert json.loads(fx.schema_text(name)) == package_schema(name), name

"""The scene in every recording: Foxglove's own schemas (what its 3D panel draws), read
back with a decoder of their own (mcap-protobuf-support, from the file's schema records)
and held to the raw channels beside them."""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import msgpack
import pytest
from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory

from formation_lib.scenario import load_scenario
from services.client import ask
from services.logger import LoggerNode
from services.messages import encode_event
from services.scene import Scene

from .zfix import finish_logging, fleet, hub

EX = Path(__file__).resolve().parents[2] / "examples"
#: The schemas Foxglove's panels know (docs.foxglove.dev, "Foxglove schemas").
FOXGLOVE = {"foxglove.FrameTransforms", "foxglove.SceneUpdate", "foxglove.PosesInFrame",
            "foxglove.Log", "foxglove.FrameTransform", "foxglove.PoseInFrame"}


class _Json(McapDecoderFactory):
    """The raw channels: JSON, as attributes."""

    def decoder_for(self, message_encoding: str, schema: Schema | None) -> Any:
        if message_encoding != "json":
            return None
        return lambda data: json.loads(data, object_hook=lambda d: SimpleNamespace(**d))


def _decoded(msg: Any) -> Any:
    """A foxglove-sdk message as the protobuf runtime decodes it from its own schema."""
    schema = type(msg).get_schema()
    decode = DecoderFactory().decoder_for("protobuf", Schema(
        id=1, name=schema.name, encoding=schema.encoding, data=bytes(schema.data)))
    assert decode is not None
    return decode(msg.encode())


def _read(path: Path) -> list[tuple[str, str, int, Any]]:
    """(topic, schema name, log time, decoded message) of every message of the file."""
    out = []
    with path.open("rb") as fh:
        reader = make_reader(fh, decoder_factories=[DecoderFactory(), _Json()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            out.append((channel.topic, schema.name if schema else "", message.log_time,
                        decoded))
    return out


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Path, dict[str, Any]]]:
    """A lockstep run of ex3 (R1 leading R2..R4) with a shape change, recorded with the
    scene; and the graph the coordinator held at its end."""
    sc = load_scenario(EX / "ex3_mobile_line_dp.toml")
    out = tmp_path_factory.mktemp("scene") / "run.mcap"
    name = "scene"
    with hub() as h:
        logger = LoggerNode(h.open(), name, out, Scene(radius=0.25))
        lstop = threading.Event()
        lt = threading.Thread(target=logger.run, args=(lstop,), daemon=True)
        lt.start()
        with fleet(h, sc, name) as (coord, nodes, stop):
            done = threading.Event()
            def run() -> None:
                coord.run(stop, 120)
                done.set()

            th = threading.Thread(target=run, daemon=True)
            th.start()
            client = h.open()
            r1 = next(n for n in nodes if n.id == "R1")
            deadline = time.monotonic() + 60
            while r1.seq < 40:
                assert time.monotonic() < deadline and th.is_alive(), "the run stalled"
                stop.wait(0.005)
            ask(client, name, "shape", {"shape": "wedge", "spacing": 2.0, "angle": 0.8,
                                        "architecture": "global"})
            assert done.wait(60)
            graph = coord.director.graph.to_dict()
            published = {n.id: n.seq for n in nodes}
        finish_logging(logger, lstop, lt, name, published, deadline)
    yield out, graph


def test_every_scene_schema_is_one_foxglove_knows(recording: Any) -> None:
    msgs = _read(recording[0])
    scene = {(t, s) for t, s, _, _ in msgs if not t.startswith("formation/")}
    assert {t for t, _ in scene} >= {"/tf", "/scene", "/log", "/trails/R1"}
    assert {s for _, s in scene} <= FOXGLOVE


def test_the_robots_transforms_are_the_raw_poses(recording: Any) -> None:
    msgs = _read(recording[0])
    raw = {(m.id, lt): m for t, _, lt, m in msgs
           if t.startswith("formation/") and t.endswith("/pose")}
    tfs = [(tr, lt) for t, _, lt, m in msgs if t == "/tf" for tr in m.transforms]
    assert len(tfs) == len(raw) > 4 * 100
    for tr, lt in tfs:
        p = raw[(tr.child_frame_id, lt)]
        assert tr.parent_frame_id == "world"
        assert (tr.translation.x, tr.translation.y) == (p.x, p.y)
        yaw = 2 * math.atan2(tr.rotation.z, tr.rotation.w)
        assert math.remainder(yaw - p.theta, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)


def _drawn_edges(entity: Any, at: dict[str, tuple[float, float]]) -> set[tuple[str, str]]:
    """The (leader, follower) pairs a line list draws, by the robots standing at its ends."""
    by_xy = {xy: rid for rid, xy in at.items()}
    pts = [(p.x, p.y) for line in entity.lines for p in line.points]
    return {(by_xy[pts[k]], by_xy[pts[k + 1]]) for k in range(0, len(pts), 2)}


def test_the_edges_drawn_are_the_graph_at_that_time(recording: Any) -> None:
    """Before the reshape the edges are the scenario's echelon (R1->R2->R3->R4), after it
    the coordinator's graph (a global wedge); each line runs between the two robots'
    poses of that moment."""
    path, graph = recording
    final = {(graph["ids"][i], graph["ids"][j]) for i in range(len(graph["ids"]))
             for j in range(len(graph["ids"])) if graph["A"][i][j] == 1}
    msgs = _read(path)
    at: dict[str, tuple[float, float]] = {}
    seen = []
    for topic, _, _, m in msgs:
        if topic.endswith("/pose") and topic.startswith("formation/"):
            at[m.id] = (m.x, m.y)
        elif topic == "/scene":
            for e in m.entities:
                if e.id == "formation/edges" and e.lines:
                    seen.append(_drawn_edges(e, at))
    assert seen[0] == {("R1", "R2"), ("R2", "R3"), ("R3", "R4")}
    assert seen[-1] == final and final != seen[0]


def test_slots_and_the_log() -> None:
    """A follower's ghost slot is its leader's pose less D e(theta_L + Gamma); events go to
    the Log panel, errors as errors; a pose with NaN draws nothing."""
    from foxglove import messages as fm

    sc = Scene()
    sc.command("f", {"version": 1, "law": "follow", "leader": "L", "range": 2.0,
                     "angle": math.pi / 2})
    out = sc.pose({"id": "L", "seq": 0, "t": 0.0, "x": 1.0, "y": 1.0, "theta": 0.0,
                   "v": 0.0, "omega": 0.0, "mode": "keep"}, 5)
    assert sc.slot_of("f") == pytest.approx((1.0, -1.0))
    assert sc.pose({"id": "f", "seq": 0, "t": math.nan, "x": 0.0, "y": 0.0, "theta": 0.0,
                    "v": 0.0, "omega": 0.0, "mode": "keep"}, 6) == []
    slots = [e for t, m in out if t == "/scene" for e in _decoded(m).entities
             if e.id == "formation/slots"]
    (c,) = slots[0].cylinders
    assert (c.pose.position.x, c.pose.position.y) == pytest.approx((1.0, -1.0), abs=1e-12)
    (topic, log), = sc.event(msgpack.unpackb(
        encode_event(1.0, "error", 3, {"message": "no pose"})), 7)
    assert topic == "/log" and isinstance(log, fm.Log)
    decoded = _decoded(log)
    assert decoded.level == 4 and "no pose" in decoded.message  # (4: ERROR)


def test_the_recording_animates(recording: Any, tmp_path: Path) -> None:
    """formation plot --animate: frames evenly spaced in simulated time, each with the
    edges of its moment, written as a GIF."""
    from PIL import Image

    from services.animate import animate, frames_of

    path, graph = recording
    frames = frames_of(path, 12)
    assert 10 <= len(frames) <= 13
    assert [f.t for f in frames] == sorted(f.t for f in frames)
    assert next(f.edges for f in frames if len(f.poses) == 4) == [
        ("R1", "R2"), ("R2", "R3"), ("R3", "R4")]
    assert frames[-1].caption.startswith("reshape") and len(frames[-1].edges) == 3
    gif = animate(path, tmp_path / "run.gif", count=4)
    with Image.open(gif) as im:
        assert im.format == "GIF" and getattr(im, "n_frames", 1) >= 4


def test_a_run_in_process_writes_the_same_scene(tmp_path: Path) -> None:
    """formation run --mcap: every pose of the npz as a transform at its simulated time,
    and the edges of the scenario's graph."""
    import numpy as np

    from services.cli import main

    assert main(["run", str(EX / "ex3_mobile_line_dp.toml"), "--out", str(tmp_path),
                 "--mcap", "--no-figure", "--quiet"]) == 0
    npz = np.load(tmp_path / "ex3_mobile_line_dp.npz")
    ids, t, P = list(npz["ids"]), npz["t"], npz["poses"]
    msgs = _read(tmp_path / "ex3_mobile_line_dp.mcap")
    tfs = [(tr, lt) for topic, _, lt, m in msgs if topic == "/tf" for tr in m.transforms]
    assert len(tfs) == P.shape[0] * P.shape[1]
    k_of = {int(round(v * 1e9)): k for k, v in enumerate(t)}
    for tr, lt in tfs:
        x, y, _ = P[k_of[lt], ids.index(tr.child_frame_id)]
        assert (tr.translation.x, tr.translation.y) == (x, y)
    at = {}
    edges = set()
    for topic, _, _, m in msgs:
        if topic.endswith("/pose"):
            at[m.id] = (m.x, m.y)
        elif topic == "/scene":
            edges |= {e for ent in m.entities if ent.id == "formation/edges" and ent.lines
                      for e in _drawn_edges(ent, at)}
    assert edges == {("R1", "R2"), ("R2", "R3"), ("R3", "R4")}

"""The live view: a Foxglove WebSocket client, connected while a lockstep run goes on,
gets scene messages whose robot poses are the poses on Zenoh; clients that misbehave or
leave disturb neither the view nor the run."""

from __future__ import annotations

import asyncio
import base64
import json
import math
import struct
import threading
import time
from pathlib import Path
from typing import Any

import websockets
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory
from websockets.typing import Subprotocol

from formation_lib.scenario import load_scenario
from services import keys
from services.messages import decode_pose
from services.scene import Scene
from services.view import View

from .zfix import fleet, hub

EX = Path(__file__).resolve().parents[2] / "examples"
PROTOCOL = Subprotocol("foxglove.sdk.v1")


async def _client(port: int, topic: str, want: int) -> list[Any]:
    """Connect, subscribe to ``topic`` and decode ``want`` of its messages with the
    schema the server advertised."""
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[PROTOCOL]) as ws:
        assert ws.subprotocol == PROTOCOL
        channels: dict[str, Any] = {}
        while topic not in channels:
            msg = json.loads(await asyncio.wait_for(ws.recv(), 20))
            if msg["op"] == "advertise":
                channels.update({c["topic"]: c for c in msg["channels"]})
        ch = channels[topic]
        decode = DecoderFactory().decoder_for("protobuf", Schema(
            id=1, name=ch["schemaName"], encoding="protobuf",
            data=base64.b64decode(ch["schema"])))
        assert decode is not None
        await ws.send(json.dumps({"op": "subscribe",
                                  "subscriptions": [{"id": 3, "channelId": ch["id"]}]}))
        got: list[Any] = []
        while len(got) < want:
            data = await asyncio.wait_for(ws.recv(), 20)
            if isinstance(data, bytes) and data[0] == 1:
                sub, _ts = struct.unpack_from("<IQ", data, 1)
                assert sub == 3
                got.append(decode(data[13:]))
        return got


async def _rude(port: int) -> None:
    """Garbage, an unknown channel, an unknown op; then gone without a word."""
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[PROTOCOL]) as ws:
        await ws.send("not json at all")
        await ws.send(b"\x07\x00garbage")
        await ws.send(json.dumps({"op": "subscribe",
                                  "subscriptions": [{"id": 1, "channelId": 999}]}))
        await ws.send(json.dumps({"op": "no-such-op"}))
        await asyncio.sleep(0.05)


def test_a_client_sees_the_fleet_move_and_rude_ones_change_nothing() -> None:
    sc = load_scenario(EX / "ex3_mobile_line_dp.toml")
    name = "view"
    with hub() as h:
        poses: set[tuple[str, float, float]] = set()
        watcher = h.open()
        sub = watcher.declare_subscriber(keys.all_poses(name), lambda s: poses.add(
            (lambda p: (p["id"], p["x"], p["y"]))(decode_pose(s.payload.to_bytes()))))
        view = View(h.open(), name, Scene(), port=0)
        vstop = threading.Event()
        vt = threading.Thread(target=view.run, args=(vstop,), daemon=True)
        vt.start()
        try:
            with fleet(h, sc, name, rtf=4.0) as (coord, nodes, stop):
                th = threading.Thread(target=coord.run, args=(stop, 2000), daemon=True)
                th.start()
                r1 = next(n for n in nodes if n.id == "R1")
                for _ in range(50):  # (connections: opened and dropped)
                    asyncio.run(_rude(view.port))
                tfs = asyncio.run(_client(view.port, "/tf", 40))
                seq0 = r1.seq
                scenes = asyncio.run(_client(view.port, "/scene", 20))
                deadline = time.monotonic() + 30
                while r1.seq < seq0 + 20:  # the run goes on after them all
                    assert time.monotonic() < deadline and th.is_alive(), "the run stalled"
                    stop.wait(0.01)
                stop.set()
                th.join(timeout=30)
        finally:
            vstop.set()
            vt.join(timeout=10)
            view.close()
            sub.undeclare()
    drawn = [(t.child_frame_id, t.translation.x, t.translation.y)
             for m in tfs for t in m.transforms]
    assert len(drawn) == 40 and {r for r, _, _ in drawn} <= {"R1", "R2", "R3", "R4"}
    assert set(drawn) <= poses  # each one a pose that was on Zenoh
    bodies = {e.id for m in scenes for e in m.entities}
    assert any(b.startswith("robot/") for b in bodies)
    assert any(e.id == "formation/edges" and e.lines for m in scenes for e in m.entities)
    assert all(math.isfinite(t.translation.x) for m in tfs for t in m.transforms)

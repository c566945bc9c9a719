"""Bare eclipse-zenoh processes: the floors the runtime is measured against.

``listen``: subscribe a key (``--watch``: another worker's, as a second subscriber),
record one-way latencies (sender's ``monotonic_ns`` in the first 8 bytes; one clock on
one machine) and write them to a file at the end.
``send``: put ``count`` messages of ``size`` bytes at ``rate`` Hz.
``skeleton``: the lockstep skeleton's robot: answer each clock tick with one message.
``follower``: the message pattern of a robot that follows a leader (``--leader``; none: a
root) in lockstep, with no work: answer tick k with one message once the leader's answer
to tick k-1 is in too (the step in the first 8 bytes), from whichever callback completes
the pair (no hand-off: the cheapest way to have that pattern).
``relay``: the message pattern of a robot whose leader's pose comes relayed in the tick
(a coordinator's ``--relay``): answer each tick with one pose message, once the leader's
pose is decoded from it, in the callback.
"""

from __future__ import annotations

import argparse
import struct
import threading
import time

import zenoh

from services import keys
from services.messages import decode_clock, decode_pose, encode_pose, unpack
from services.zconf import zenoh_config


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("role", choices=["listen", "send", "skeleton", "follower", "relay"])
    ap.add_argument("--connect", required=True)
    ap.add_argument("--fleet", default="bench")
    ap.add_argument("--id", default="w0")
    ap.add_argument("--size", type=int, default=110)
    ap.add_argument("--count", type=int, default=200)
    ap.add_argument("--rate", type=float, default=20.0)
    ap.add_argument("--out", default="")
    ap.add_argument("--leader", default="")
    ap.add_argument("--watch", default="")
    a = ap.parse_args()
    done = threading.Event()
    with zenoh.open(zenoh_config("client", connect=[a.connect])) as s:
        if a.role == "listen":
            lat: list[int] = []

            def on(sample: zenoh.Sample) -> None:
                now = time.monotonic_ns()
                b = sample.payload.to_bytes()
                (sent,) = struct.unpack_from("<q", b)
                if sent < 0:
                    done.set()
                    return
                lat.append(now - sent)
            sub = s.declare_subscriber(keys.pose(a.fleet, a.watch or a.id), on)
            tok = s.liveliness().declare_token(keys.alive(a.fleet, a.id))
            done.wait(120)
            tok.undeclare()
            sub.undeclare()
            with open(a.out, "w") as fh:
                fh.write("\n".join(map(str, lat)))
        elif a.role == "send":
            pub = s.declare_publisher(keys.pose(a.fleet, a.id), express=True)
            pad = b"\0" * max(0, a.size - 8)
            nxt = time.monotonic()
            for _ in range(a.count):
                nxt += 1.0 / a.rate
                done.wait(max(0.0, nxt - time.monotonic()))
                pub.put(struct.pack("<q", time.monotonic_ns()) + pad)
            pub.put(struct.pack("<q", -1) + pad)
            time.sleep(0.2)  # let the end marker leave before the session closes
        elif a.role == "follower":
            follower(s, a.fleet, a.id, a.leader, a.size, done)
        elif a.role == "relay":
            relayed(s, a.fleet, a.id, a.leader, done)
        else:
            pub = s.declare_publisher(keys.pose(a.fleet, a.id), express=True,
                                      congestion_control=zenoh.CongestionControl.BLOCK)
            pad = b"\0" * a.size

            def tick(sample: zenoh.Sample) -> None:
                b = sample.payload.to_bytes()
                if b[:1] == b"S":
                    done.set()
                else:
                    pub.put(pad)
            sub = s.declare_subscriber(keys.clock(a.fleet), tick)
            tok = s.liveliness().declare_token(keys.alive(a.fleet, a.id))
            done.wait(600)
            tok.undeclare()
            sub.undeclare()
    return 0


def follower(s: zenoh.Session, fleet: str, me: str, leader: str, size: int,
             done: threading.Event) -> None:
    pub = s.declare_publisher(keys.pose(fleet, me), express=True,
                              congestion_control=zenoh.CongestionControl.BLOCK)
    pad = b"\0" * max(0, size - 8)
    lock = threading.Lock()  # the two callbacks may run on two threads
    st = {"tick": 0, "lead": 0, "sent": 0}

    def answer() -> None:
        k = st["tick"]
        if k > st["sent"] and (not leader or st["lead"] >= k - 1):
            st["sent"] = k
            pub.put(struct.pack("<q", k) + pad)

    def tick(sample: zenoh.Sample) -> None:
        b = sample.payload.to_bytes()
        if b[:1] == b"S":
            done.set()
            return
        with lock:
            st["tick"] = unpack(b)["step"]
            answer()

    def lead(sample: zenoh.Sample) -> None:
        (k,) = struct.unpack_from("<q", sample.payload.to_bytes())
        with lock:
            st["lead"] = max(st["lead"], k)
            answer()
    subs = [s.declare_subscriber(keys.clock(fleet), tick)]
    if leader:
        subs.append(s.declare_subscriber(keys.pose(fleet, leader), lead))
    tok = s.liveliness().declare_token(keys.alive(fleet, me))
    done.wait(600)
    tok.undeclare()
    for sub in subs:
        sub.undeclare()


def relayed(s: zenoh.Session, fleet: str, me: str, leader: str,
            done: threading.Event) -> None:
    pub = s.declare_publisher(keys.pose(fleet, me), express=True,
                              congestion_control=zenoh.CongestionControl.BLOCK)

    def tick(sample: zenoh.Sample) -> None:
        b = sample.payload.to_bytes()
        if b[:1] == b"S":
            done.set()
            return
        d = decode_clock(b)
        if leader and leader in d["poses"]:
            decode_pose(d["poses"][leader], expect_id=leader)
        pub.put(encode_pose(me, d["step"], d["t"], (1.0, 2.0, 0.5), 0.5, 0.01, "keep"))
    sub = s.declare_subscriber(keys.clock(fleet), tick)
    tok = s.liveliness().declare_token(keys.alive(fleet, me))
    done.wait(600)
    tok.undeclare()
    sub.undeclare()


if __name__ == "__main__":
    raise SystemExit(main())

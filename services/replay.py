"""Reading a logger MCAP back: trajectories, events, the final graph, a figure."""

from __future__ import annotations

import bisect
import itertools
import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from mcap.exceptions import InvalidMagic, McapError
from mcap.records import Channel, Footer, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from formation_lib.angles import wrap
from formation_lib.director import ASKABLE, due_step
from formation_lib.errors import finite_number
from formation_lib.graph import FormationGraph
from formation_lib.spec import Event

from .intake import new_life

if TYPE_CHECKING:
    from formation_lib.engine import Setup

__all__ = ["Recording", "RecordingError", "asked_changes", "iter_mcap", "read_recording",
           "recover_mcap", "with_changes"]

class RecordingError(ValueError):
    """A file is not an MCAP recording at all (a logger killed before it wrote anything
    whole is still one: an empty one)."""


@dataclass
class Recording:
    """Poses by robot and step, the events, and the last graph announced."""

    ids: list[str]
    t: np.ndarray
    poses: np.ndarray  # (K, N, 3), NaN where a robot published nothing
    events: list[dict[str, Any]]
    graph: FormationGraph | None
    counts: dict[str, int]
    complete: bool = True  # False: the file ends early (logger killed); read to its last chunk
    # (K, N): when the logger received each pose (s, its wall clock), NaN where none
    received: np.ndarray | None = None
    # messages left out because they are not what the logger writes (not JSON, a pose
    # without finite x, y, theta, t or a whole seq >= 0, an event whose graph is invalid)
    skipped: int = 0
    # the step of row 0 (0 unless the first pose logged is of a step past STEP_SLACK:
    # a logger started late in a long run)
    first_step: int = 0
    # well-formed poses left out because their seq lies far from the run's other steps
    # (see :func:`read_recording`)
    outliers: int = 0
    # each robot's columns of :attr:`ids`, in the order of its lives: ``[rid]``, or
    # ``[rid, rid#2, ...]`` for a robot started again that counted its steps anew
    lives: dict[str, list[str]] = field(default_factory=dict)

    def column(self) -> dict[str, int]:
        """Each id's column in :attr:`poses` (a look-up, not ``ids.index``: linear in
        the fleet, where a look-up per robot by ``index`` was quadratic)."""
        return {r: j for j, r in enumerate(self.ids)}

    @property
    def steps(self) -> np.ndarray:
        """The step (pose ``seq``) of each row of :attr:`poses`."""
        return self.first_step + np.arange(len(self.t))

    def frame_at(self, t: float | None = None,
                 among: list[str] | None = None) -> np.ndarray:
        """Every robot's newest pose received at or before ``t`` (s, the logger's clock),
        as an ``(N, 3)`` array in the order of :attr:`ids`, NaN for a robot with none.

        ``t`` defaults to the last instant at which every robot of ``among`` (default:
        all, each in its newest life) had been heard from. In real time this, not a row
        of :attr:`poses`, is the formation at one instant: each robot counts its own
        steps, so the robots' step k are not one instant (a few steps apart is a few
        times 2.5 cm at 0.5 m/s). A robot's earlier life is NaN from the instant its
        next was first heard from.
        """
        if self.received is None:
            raise ValueError("this recording has no receive times")
        unknown = sorted(set(among or ()) - set(self.ids))
        if unknown:
            raise ValueError(f"no poses of {unknown} in this recording (it has {self.ids})")
        # When each column stops being the robot: its next life's first pose (inf: never).
        col = self.column()
        until = np.full(len(self.ids), np.inf)
        for names in self.lives.values():
            for was, then in itertools.pairwise(names):
                until[col[was]] = np.nanmin(self.received[:, col[then]])
        if t is None:
            if among is None:
                among = [c for c in self.ids if until[col[c]] == np.inf]
            at = [col[r] for r in among]
            t = min((float(np.nanmax(c)) for c in self.received[:, at].T
                     if np.isfinite(c).any()), default=-np.inf)
        heard = np.where(self.received <= t, self.received, -np.inf)  # NaN <= t is False
        newest, each = np.argmax(heard, axis=0), np.arange(len(self.ids))
        out = self.poses[newest, each]  # (fancy indexing: a copy)
        out[~np.isfinite(heard[newest, each]) | (until <= t)] = np.nan
        return out

    def frame_interpolated(self, t: float | None = None,
                           among: list[str] | None = None) -> np.ndarray:
        """Every robot's pose at the instant ``t`` (s, the logger's clock), interpolated
        between its poses received just before and just after it (headings the short
        way round), as an ``(N, 3)`` array in the order of :attr:`ids`; NaN for a robot
        not heard from on both sides of ``t`` (a robot's pose at exactly ``t`` counts).

        ``t`` defaults to the last instant at which every robot of ``among`` (default:
        all, each in its newest life) had been heard from: :meth:`frame_at` takes each
        robot's newest pose by then, which in real time is up to a period old (2.5 cm at
        0.5 m/s and 20 Hz); this is the formation at that one instant.
        """
        if self.received is None:
            raise ValueError("this recording has no receive times")
        unknown = sorted(set(among or ()) - set(self.ids))
        if unknown:
            raise ValueError(f"no poses of {unknown} in this recording (it has {self.ids})")
        if t is None:
            live = among if among is not None else [
                c for c in self.ids if all(c not in names[:-1] for names in self.lives.values())]
            col = self.column()
            at = [col[r] for r in live]
            t = min((float(np.nanmax(c)) for c in self.received[:, at].T
                     if np.isfinite(c).any()), default=-np.inf)
        out = np.full((len(self.ids), 3), np.nan)
        for j in range(len(self.ids)):
            rows = np.flatnonzero(np.isfinite(self.received[:, j]))
            if not len(rows):
                continue
            when = self.received[rows, j]
            order = np.argsort(when, kind="stable")
            rows, when = rows[order], when[order]
            if not when[0] <= t <= when[-1]:
                continue
            P = self.poses[rows, j]
            out[j, 0] = np.interp(t, when, P[:, 0])
            out[j, 1] = np.interp(t, when, P[:, 1])
            out[j, 2] = float(wrap(np.interp(t, when, np.unwrap(P[:, 2]))))
        return out


class _Stream:
    """Records of an MCAP in file order, stopping cleanly where a killed writer stopped."""

    def __init__(self, path: str | Path, validate_crcs: bool = True) -> None:
        self.path, self.validate_crcs = path, validate_crcs
        self.complete = False
        self.error: str | None = None

    def records(self) -> Any:
        with open(self.path, "rb") as fh:
            first = True
            try:
                for rec in StreamReader(fh, skip_magic=False, emit_chunks=False,
                                        validate_crcs=self.validate_crcs).records:
                    first = False
                    if isinstance(rec, Footer):
                        self.complete = True
                    yield rec
            except (McapError, EOFError, ValueError) as exc:
                if first and isinstance(exc, InvalidMagic):  # not an MCAP file at all
                    raise RecordingError(f"{self.path} is not an MCAP recording "
                                         f"({exc})") from None
                # A chunk cut short (SIGKILL mid-write): everything before it is whole.
                self.error = f"{type(exc).__name__}: {exc}"


def iter_mcap(path: str | Path, validate_crcs: bool = True) -> Any:
    """``(channel, message)`` pairs of a logger MCAP, in the order they were written.

    Works on a finished file and on one whose writer was killed (no summary, last
    chunk incomplete): it then stops at the last complete chunk. The generator's
    return value (``StopIteration.value``) is True when the file was complete.
    """
    st = _Stream(path, validate_crcs)
    channels: dict[int, Channel] = {}
    for rec in st.records():
        if isinstance(rec, Channel):
            channels[rec.id] = rec
        elif isinstance(rec, Message) and rec.channel_id in channels:
            yield channels[rec.channel_id], rec
    return st.complete


def recover_mcap(src: str | Path, dst: str | Path) -> int:
    """Rewrite a logger MCAP cut short by a crash as a finished, indexed file (summary,
    chunk and message indexes) that any MCAP tool opens; returns messages kept."""
    records = _Stream(src).records()
    # The first record read before the output is opened: a source that is missing or no
    # MCAP at all leaves no output behind.
    first = next(records, None)
    n = 0
    with open(dst, "wb") as out:
        w = Writer(out, chunk_size=64 * 1024, compression=CompressionType.ZSTD)
        w.start(profile="", library="formation recover")
        schema_ids: dict[int, int] = {0: 0}
        channel_ids: dict[int, int] = {}
        for rec in itertools.chain([] if first is None else [first], records):
            if isinstance(rec, Schema):
                schema_ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel):
                channel_ids[rec.id] = w.register_channel(
                    rec.topic, rec.message_encoding, schema_ids.get(rec.schema_id, 0),
                    rec.metadata)
            elif isinstance(rec, Message) and rec.channel_id in channel_ids:
                w.add_message(channel_ids[rec.channel_id], rec.log_time, rec.data,
                              rec.publish_time, rec.sequence)
                n += 1
        w.finish()
    return n


STEP_SLACK = 10_000  # steps: a gap in the steps logged that is always laid out
STEP_DENSITY = 4  # rows laid out per step logged, at most (beyond STEP_SLACK)


def _step_layout(seqs: set[int]) -> tuple[int, int, int]:
    """``(first, lo, stop)``: the steps ``seqs`` logged are laid out in rows
    ``first .. stop - 1``, and those in ``lo .. stop - 1`` are kept.

    A pose's ``seq`` is any integer >= 0 on the wire and the rows are dense, so one
    stray pose (a seq of 2**40, published by anyone on a robot's key) would ask for
    terabytes. The steps kept are therefore the longest run of consecutive logged
    steps (the earliest of equals) whose span is at most ``STEP_DENSITY`` rows per
    step plus ``STEP_SLACK``: whatever was published, the rows are at most 4 × the
    steps logged plus 20 000, while a run with no strays (even one that lost most
    of its poses for a while, or a late logger's) keeps every step. Rows start at
    step 0 unless the first step kept is past ``STEP_SLACK`` (a logger that started
    late in a long run).
    """
    order = sorted(seqs)
    if not order:
        return 0, 0, 0
    n = len(order)
    lo, hi = 0, n - 1
    if order[hi] - order[lo] - STEP_DENSITY * (n - 1) > STEP_SLACK:  # not all of it fits
        # Window [i, e] fits iff g[e] - g[i] <= STEP_SLACK (its span less 4 a step). The
        # smallest such i is the first where the running maximum of g reaches
        # g[e] - STEP_SLACK.
        g = [s - STEP_DENSITY * k for k, s in enumerate(order)]
        top = list(itertools.accumulate(g, max))
        lo, hi = 0, 0
        for e, ge in enumerate(g):
            i = bisect.bisect_left(top, ge - STEP_SLACK, 0, e + 1)
            if e - i > hi - lo:
                lo, hi = i, e
    first = 0 if order[lo] <= STEP_SLACK else order[lo]
    return first, order[lo], order[hi] + 1


def read_recording(path: str | Path, validate_crcs: bool = True) -> Recording:
    """Read a logger MCAP (CRCs checked); row ``k`` of the poses is step (``seq``)
    ``first_step + k``, and ``first_step`` is 0 but for a logger that started late in a
    long run.

    A file whose logger was killed is read up to its last complete chunk
    (``complete`` is then False). Poses of steps far from the run's others (by the rule
    of :func:`_step_layout`) are left out and counted in ``outliers``.

    A robot process started again under its id begins a new life with its first pose
    going back after its liveliness token went (as the coordinator takes it: the old
    life's last poses can be logged after the token's delete, the new life's first
    ahead of its new token). A life that goes on from the steps of the one before
    (lockstep: the fleet's step) stays in the robot's column, but for the pose it gives
    before its first tick (seq 0: left out, counted in ``outliers``); one that counts its
    steps anew (real time, from 0) would overwrite the rows before, and gets a column
    of its own, ``<id>#2`` (then ``#3``, ...; ``#`` is never in an id): see
    :attr:`Recording.lives`.
    """
    # (robot, life) -> seq -> (t, x, y, theta, received)
    by_life: dict[tuple[str, int], dict[int, tuple[float, float, float, float, float]]] = {}
    life: dict[str, int] = {}
    top: dict[str, int] = {}  # each robot's largest seq in its current life
    gone: set[str] = set()  # robots whose token went (their next pose going back: a life)
    events: list[dict[str, Any]] = []
    counts: dict[str, int] = {}
    graph = None
    skipped = 0
    it = iter_mcap(path, validate_crcs)
    complete = False
    while True:
        try:
            channel, message = next(it)
        except StopIteration as done:
            complete = bool(done.value)
            break
        topic = channel.topic
        counts[topic] = counts.get(topic, 0) + 1
        if channel.message_encoding != "json":
            continue  # (the scene drawn from the raw channels: services/scene.py)
        try:
            msg = json.loads(message.data)
        except (ValueError, UnicodeDecodeError):
            skipped += 1
            continue
        if not isinstance(msg, dict):
            skipped += 1
        elif topic.endswith("/pose") and "seq" in msg:
            seq, rid = msg["seq"], msg.get("id")
            vals = [msg.get(k) for k in ("t", "x", "y", "theta")]
            if (isinstance(rid, str) and isinstance(seq, int) and not isinstance(seq, bool)
                    and seq >= 0 and all(finite_number(v) for v in vals)):
                if new_life(rid in gone, top.get(rid), seq):
                    gone.discard(rid)
                    life[rid] += 1
                    top[rid] = seq
                life.setdefault(rid, 0)
                top[rid] = max(top.get(rid, seq), seq)
                by_life.setdefault((rid, life[rid]), {})[seq] = (
                    *vals, message.log_time * 1e-9)
            else:
                skipped += 1
        elif topic.endswith("/alive"):
            rid, up = msg.get("id"), msg.get("alive")
            if not (isinstance(rid, str) and isinstance(up, bool)):
                skipped += 1
            elif not up and rid in top:
                gone.add(rid)
        elif topic.endswith("/events"):
            events.append(msg)
            detail = msg.get("detail")
            g = detail.get("graph") if isinstance(detail, dict) else None
            if g is not None:
                try:
                    graph = FormationGraph.from_dict(g)
                except ValueError:
                    skipped += 1
    first, lo, stop = _step_layout({s for d in by_life.values() for s in d})
    outliers = sum(1 for d in by_life.values() for s in d if not lo <= s < stop)
    columns: dict[str, dict[int, tuple[float, float, float, float, float]]] = {}
    lives: dict[str, list[str]] = {}
    for (rid, _), d in sorted(by_life.items()):
        kept = {s: row for s, row in d.items() if lo <= s < stop}
        if not kept:
            continue
        names = lives.setdefault(rid, [])
        if names:
            prev = columns[names[-1]]
            ended = max(prev)
            lowest, *rest = sorted(kept)
            if not rest or rest[0] > ended:  # goes on from the life before
                if lowest <= ended:  # its pose before its first tick
                    del kept[lowest]
                    outliers += 1
                prev.update(kept)
                continue
        names.append(rid if not names else f"{rid}#{len(names) + 1}")
        columns[names[-1]] = kept
    ids = sorted(columns)
    steps = stop - first
    poses = np.full((steps, len(ids), 3), np.nan)
    t = np.full(steps, np.nan)
    received = np.full((steps, len(ids)), np.nan)
    for j, col in enumerate(ids):
        for seq, (tt, x, y, th, heard) in columns[col].items():
            k = seq - first
            poses[k, j] = (x, y, th)
            t[k] = tt
            received[k, j] = heard
    return Recording(ids=ids, t=t, poses=poses, events=events, graph=graph, counts=counts,
                     complete=complete, received=received, skipped=skipped,
                     first_step=first, outliers=outliers, lives=lives)


def asked_changes(rec: Recording, dt: float) -> tuple[list[Event], int]:
    """The changes asked of the coordinator during a recorded run (its ``change``
    events), as timed events at the times of the steps they were made at (``dt``: the
    run's step, s); and how many ``change`` events were left out as not well formed."""
    out: list[Event] = []
    bad = 0
    for e in rec.events:
        if e.get("kind") != "change":
            continue
        d = e.get("detail")
        step = d.get("step") if isinstance(d, dict) else None
        if (not isinstance(d, dict) or d.get("change") not in ASKABLE
                or not isinstance(d.get("args"), dict) or isinstance(step, bool)
                or not isinstance(step, int) or step < 0):
            bad += 1
            continue
        out.append(Event(t=step * dt, kind=d["change"], args=d["args"]))
    return out, bad


def with_changes(setup: Setup, changes: list[Event]) -> Setup:
    """``setup`` with ``changes`` (at step times, as :func:`asked_changes` gives them)
    among its timed events, in the order a lockstep coordinator makes them: at a step,
    the changes asked for first, then the timed events due."""
    dt = setup.dt
    keyed = ([(due_step(e.t, dt), 0, i, e) for i, e in enumerate(changes)]
             + [(due_step(e.t, dt), 1, i, e) for i, e in enumerate(setup.events)])
    # Each at its step's own time: the director's stable sort by time then keeps the
    # order (an event at 1.01 s is made at 1.05 s, after a change asked at that step).
    events = tuple(Event(t=k * dt, kind=e.kind, args=e.args) for k, _, _, e in sorted(
        keyed, key=lambda x: x[:3]))
    return replace(setup, events=events)

"""SIGTERM stops a service whatever its main thread is doing.

A robot's loop waits on its inbox with ``queue.SimpleQueue.get(timeout)``. When a signal
handler ran in the main thread during that wait and the main thread got the GIL back
only after the timeout had passed, CPython 3.11 waited on with no timeout at all: a
robot whose inbox stayed empty never exited (one SIGTERM in about 500 in a storm of
robot processes; the churn fault test once). The services now take the signals in a
thread of their own.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Six rounds of: a main thread waiting on an empty SimpleQueue (timeout 0.02 s), another
# thread holding the GIL for up to 0.1 s at a time, and a SIGTERM. Each round must see
# its stop; on the code before, a round hung (with no put to come) in about every other.
PROBE = """
import os, queue, signal, sys, threading, time
from services.cli import _stop_signals
signals = _stop_signals()  # (held: the block lasts as long as the probe)
stop = signals.__enter__()
sys.setswitchinterval(0.1)
q = queue.SimpleQueue()
done = threading.Event()
def hog():
    while not done.is_set():
        pass
threading.Thread(target=hog, daemon=True).start()
for k in range(6):
    stop.clear()
    threading.Timer(0.05 + 0.013 * k, os.kill, (os.getpid(), signal.SIGTERM)).start()
    while not stop.is_set():
        try:
            q.get(timeout=0.02)
        except queue.Empty:
            pass
    print("round", k, flush=True)
done.set()
"""


def test_sigterm_stops_a_main_thread_waiting_on_a_simple_queue() -> None:
    res = subprocess.run([sys.executable, "-c", PROBE], cwd=ROOT, capture_output=True,
                         text=True, timeout=30)
    assert res.returncode == 0, res.stderr
    assert res.stdout.split("\n")[:6] == [f"round {k}" for k in range(6)], res.stdout


def test_the_signals_are_blocked_in_every_thread_but_their_own() -> None:
    """Threads inherit the mask: Zenoh's, started in the block, never take the signals."""
    code = """
import signal, threading
from services.cli import STOP_SIGNALS, _stop_signals
mask = lambda: signal.pthread_sigmask(signal.SIG_BLOCK, [])
with _stop_signals():
    got = []
    t = threading.Thread(target=lambda: got.append(mask()))
    t.start(); t.join()
    names = sorted(t.name for t in threading.enumerate())
    print(STOP_SIGNALS <= mask(), STOP_SIGNALS <= got[0], "stop-signals" in names)
after = sorted(t.name for t in threading.enumerate())
print(bool(STOP_SIGNALS & mask()), "stop-signals" in after,
      signal.getsignal(signal.SIGTERM) is signal.SIG_DFL)
"""
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    # ... and after the block, nothing of it is left: no mask, no thread, no handler.
    assert res.stdout.split() == ["True", "True", "True", "False", "False", "True"], res.stdout

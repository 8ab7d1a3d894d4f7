"""Ctrl-C stops every long call of the bindings within half a second, and the next call
runs normally (docs/RELIABILITY.md, "Interrupts").

Each case runs in a child process: SIGINT is sent one second into a call that would take
several seconds, and the child measures how long the call took to raise
``KeyboardInterrupt`` after the signal was taken (Python runs a signal handler when the
waiting call polls for it, every 20 ms). The EMD case is in test_emd.py."""

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
IMAGE = ROOT / "assets" / "examples" / "chair" / "rgb.png"
CHAIR = ROOT / "assets" / "templates" / "chair" / "chair_0000"

#: Inputs (made before "ready") and the call, each several seconds of work on 2 cores.
CASES = {
    "knn": ("p = rng.random((3_000_000, 3), dtype=np.float32); q = p[:1_000_000].copy()",
            "godeform.knn(p, q, 32)"),
    "kdtree": ("p = rng.random((24_000_000, 3), dtype=np.float32)", "godeform.KdTree(p)"),
    "chamfer_kdtree": ("a = rng.random((3_000_000, 3), dtype=np.float32); b = a[::-1] + 0.01",
                       "godeform.chamfer(a, b, method='kdtree')"),
    "chamfer_brute": ("a = rng.random((200_000, 3), dtype=np.float32); b = a + 0.01",
                      "godeform.chamfer(a, b, method='brute')"),
    "farthest_point_sampling": ("p = rng.random((2_000_000, 3), dtype=np.float32)",
                                "godeform.farthest_point_sampling(p, 20_000)"),
    "prepare": ("m = godeform.Model(device='cpu'); p = rng.random((8_000_000, 3), dtype=np.float32)",
                "m.prepare(p)"),
    "deform": (f"m = godeform.Model(device='cpu'); t = m.prepare({str(CHAIR)!r}); "
               f"im = godeform.read_image({str(IMAGE)!r})",
               "m.deform(t, [im] * 400)"),
}

CHILD = """
import signal, time, numpy as np, godeform
taken = []
def handler(signum, frame):
    taken.append(time.monotonic())
    raise KeyboardInterrupt
signal.signal(signal.SIGINT, handler)
rng = np.random.default_rng(0)
{setup}
print('ready', flush=True)
start = time.monotonic()
try:
    {call}
    print('finished', time.monotonic() - start, flush=True)
except KeyboardInterrupt:
    print('interrupted', time.monotonic() - taken[0], flush=True)
print('after', godeform.knn(rng.random((600, 3), dtype=np.float32), rng.random((5, 3), dtype=np.float32), 2)[0].shape, flush=True)
"""


@pytest.mark.parametrize("case", sorted(CASES))
def test_ctrl_c_stops_a_long_call_within_half_a_second(case):
    setup, call = CASES[case]
    code = CHILD.format(setup=setup, call=call)
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "ready", child.communicate()[1]
    time.sleep(1.0)
    child.send_signal(signal.SIGINT)
    out, err = child.communicate(timeout=300)
    assert child.returncode == 0, err
    lines = out.split("\n")
    word, seconds = lines[0].split()
    assert word == "interrupted", out
    assert float(seconds) < 0.5, f"{case}: {seconds} s from the signal to KeyboardInterrupt"
    assert lines[1] == "after (5, 2)", out

"""Exact EMD against scipy's linear_sum_assignment and POT's ot.emd."""

import numpy as np
import ot
import pytest
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

import godeform
from conftest import grid_cloud, random_cloud


@pytest.mark.parametrize("n", [1, 2, 7, 33, 100, 500, 1025])
@pytest.mark.parametrize("tied", [False, True])
def test_exact_matches_scipy_and_pot(rng, n, tied):
    a = grid_cloud(rng, n, 3) if tied else random_cloud(rng, n)
    b = grid_cloud(rng, n, 3) if tied else random_cloud(rng, n, 0.7, 0.2)
    cost = cdist(a.astype(np.float64), b.astype(np.float64))
    rows, cols = linear_sum_assignment(cost)
    optimum = cost[rows, cols].mean()
    r = godeform.emd(a, b)
    assert sorted(r.assignment.tolist()) == list(range(n)), "a bijection"
    assert r.distance == pytest.approx(optimum, rel=1e-5, abs=1e-9)
    assert cost[np.arange(n), r.assignment].mean() == pytest.approx(r.distance, rel=1e-6, abs=1e-9)
    assert abs(r.gap) <= 1e-5 * max(optimum, 1e-9)
    if n <= 500:
        weights = np.full(n, 1.0 / n)
        assert ot.emd2(weights, weights, cost) == pytest.approx(optimum, rel=1e-6, abs=1e-9)


def test_approximate_mode_certifies_its_gap(rng):
    a, b = random_cloud(rng, 800), random_cloud(rng, 800, 1.0, 0.1)
    cost = cdist(a.astype(np.float64), b.astype(np.float64))
    rows, cols = linear_sum_assignment(cost)
    optimum = cost[rows, cols].mean()
    for gap in (1e-1, 1e-2, 1e-3):
        r = godeform.emd(a, b, max_relative_gap=gap)
        assert sorted(r.assignment.tolist()) == list(range(800))
        assert r.lower_bound <= optimum * (1 + 1e-9) <= r.distance * (1 + 2e-9)
        assert r.gap <= gap * r.distance * (1 + 1e-9)
    with pytest.raises(ValueError, match="max_relative_gap"):
        godeform.emd(a, b, max_relative_gap=-1.0)


def test_batches(rng):
    a = random_cloud(rng, 3 * 64).reshape(3, 64, 3)
    b = random_cloud(rng, 3 * 64).reshape(3, 64, 3)
    distances, assignments, gaps = godeform.emd_batch(a, b)
    for i in range(3):
        one = godeform.emd(a[i], b[i])
        assert distances[i] == one.distance
        np.testing.assert_array_equal(assignments[i], one.assignment)
    with pytest.raises(ValueError, match="same shape"):
        godeform.emd_batch(a, b[:, :10].copy())


@pytest.mark.parametrize("n", [3, 64, 300])
@pytest.mark.parametrize("mismatch", [0.0, 0.3, 1.0])
def test_part_aware_emd_matches_scipy_on_the_penalised_cost(rng, n, mismatch):
    a, b = random_cloud(rng, n), random_cloud(rng, n, 0.7, 0.2)
    la = rng.integers(0, 4, n).astype(np.uint32)
    lb = rng.integers(0, 4, n).astype(np.uint32)
    cost = cdist(a.astype(np.float64), b.astype(np.float64)) + mismatch * (la[:, None] != lb[None, :])
    rows, cols = linear_sum_assignment(cost)
    r = godeform.emd(a, b, labels_a=la, labels_b=lb, mismatch_cost=mismatch)
    assert sorted(r.assignment.tolist()) == list(range(n))
    assert r.distance == pytest.approx(cost[rows, cols].mean(), rel=1e-5, abs=1e-9)
    assert cost[np.arange(n), r.assignment].mean() == pytest.approx(r.distance, rel=1e-6, abs=1e-9)


def test_part_aware_emd_refuses_half_the_labels_and_bad_costs(rng):
    a, b = random_cloud(rng, 5), random_cloud(rng, 5)
    labels = np.zeros(5, np.uint32)
    with pytest.raises(ValueError, match="together"):
        godeform.emd(a, b, labels_a=labels)
    with pytest.raises(ValueError, match="mismatch cost"):
        godeform.emd(a, b, labels_a=labels, labels_b=labels, mismatch_cost=-1.0)
    with pytest.raises(ValueError, match="labels"):
        godeform.emd(a, b, labels_a=labels[:4], labels_b=labels, mismatch_cost=0.3)
    with pytest.raises(TypeError, match="dtype"):
        godeform.emd(a, b, labels_a=labels.astype(np.int64), labels_b=labels, mismatch_cost=0.3)


def test_emd_beyond_the_memory_budget_is_refused_not_fatal():
    big = np.zeros((40000, 3), np.float32)
    with pytest.raises(ValueError, match="max_relative_gap"):
        godeform.emd(big, big)
    with pytest.raises(ValueError, match="beyond"):
        godeform.chamfer(np.full((4, 3), 3e19, np.float32), np.zeros((4, 3), np.float32))



def test_ctrl_c_interrupts_a_long_emd_and_later_calls_still_run():
    """SIGINT half a second into an exact EMD of 12 000 points (about 8 s of work on 2
    cores) raises KeyboardInterrupt well before it would end (the cost matrix, filled
    first, is not interruptible), and the next call runs normally."""
    import signal
    import subprocess
    import sys
    import time

    code = (
        "import signal, time, numpy as np, godeform\n"
        # A shell that starts jobs in the background (as CI runners may) leaves SIGINT
        # ignored, and Python then installs no KeyboardInterrupt handler: restore it.
        "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
        "rng = np.random.default_rng(0)\n"
        "a = rng.random((12000, 3), dtype=np.float32)\n"
        "b = rng.random((12000, 3), dtype=np.float32) + 0.5\n"
        "print('ready', flush=True)\n"
        "t = time.monotonic()\n"
        "try:\n"
        "    godeform.emd(a, b)\n"
        "    print('finished', time.monotonic() - t, flush=True)\n"
        "except KeyboardInterrupt:\n"
        "    print('interrupted', time.monotonic() - t, flush=True)\n"
        "print('after', godeform.emd(a[:50], a[:50]).distance, flush=True)\n"
    )
    child = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert child.stdout.readline().strip() == "ready"
    time.sleep(0.5)
    child.send_signal(signal.SIGINT)
    out, err = child.communicate(timeout=120)
    assert child.returncode == 0, err
    lines = out.split("\n")
    word, seconds = lines[0].split()
    assert word == "interrupted", out
    assert float(seconds) < 4.0, out
    assert lines[1] == "after 0.0", out

"""The GIL is released while the core runs: a Python thread keeps running
beside an estimate, and estimators on two threads give the depth of one."""

import threading
import time

import numpy as np

import corrdepth
from test_estimator import tuple_inputs


def test_python_runs_while_the_core_estimates(repository):
    inputs = tuple_inputs(corrdepth.import_sequence(repository / "fixtures/scenes/scene_000042"))[:4]
    estimator = corrdepth.Estimator(spec="small")
    started = time.perf_counter()
    estimator.estimate(*inputs)
    one = time.perf_counter() - started
    done = threading.Event()

    def estimate_a_few():
        for _ in range(4):
            estimator.estimate(*inputs)
        done.set()

    worker = threading.Thread(target=estimate_a_few)
    ticks = [time.perf_counter()]
    worker.start()
    while not done.is_set():
        ticks.append(time.perf_counter())
    worker.join()
    # Holding the GIL, each estimate would stop this loop for its whole length;
    # released, the loop only waits for the thread switches around each call.
    longest = np.diff(ticks).max()
    assert longest < one / 2, f"the loop stopped for {longest * 1e3:.1f} ms; one estimate takes {one * 1e3:.1f} ms"


def test_two_threads_two_estimators_same_depth(repository):
    inputs = tuple_inputs(corrdepth.import_sequence(repository / "fixtures/scenes/scene_000007"))[:4]
    expected = corrdepth.Estimator().estimate(*inputs)
    results = [None, None]

    def run(slot):
        results[slot] = corrdepth.Estimator().estimate(*inputs)

    threads = [threading.Thread(target=run, args=(slot,)) for slot in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    for depth in results:
        np.testing.assert_array_equal(depth, expected)

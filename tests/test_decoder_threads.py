"""One ContactDecoder shared by several Python threads: concurrent calls give the
sequential answers, and predict releases the GIL while it runs."""

from __future__ import annotations

import pathlib
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from test_decoder_load import checkpoint, inputs, make_config

import zerotouch

FIELDS = ("deformation", "contact", "wrench", "fstar", "latent", "attention")


@pytest.mark.parametrize("num_threads", [1, 2])
def test_concurrent_predicts_match_sequential_calls(tmp_path: pathlib.Path, num_threads: int) -> None:
    decoder = zerotouch.ContactDecoder.load(checkpoint(tmp_path, dim=16, heads=4), num_threads=num_threads)
    config = decoder.config
    jobs = [inputs(config, batch=1 + i % 4, tokens=3 + i, seed=i) for i in range(12)]
    sequential = [decoder.predict(*job, return_attention=True) for job in jobs]
    with ThreadPoolExecutor(max_workers=4) as pool:
        for _ in range(3):
            futures = [pool.submit(decoder.predict, *job, return_attention=True) for job in jobs]
            for want, future in zip(sequential, futures):
                got = future.result()
                for field in FIELDS:
                    np.testing.assert_allclose(getattr(got, field), getattr(want, field), rtol=1e-6, atol=1e-7)


def test_predict_releases_the_gil(tmp_path: pathlib.Path) -> None:
    """While a worker thread is inside predict, the main thread keeps running.

    The switch interval is raised to 2 s, so a thread holding the GIL is not
    preempted for the worker's ~0.3 s of back-to-back predict calls: the main
    thread only makes progress if predict lets go of the GIL.
    """
    config = make_config(dim=32, heads=4, depth=2, grid=[8, 8], visual_dim=32)
    decoder = zerotouch.ContactDecoder.load(checkpoint(tmp_path, **config), num_threads=1)
    visual, gripper, gravity = inputs(config, batch=4, tokens=200)
    decoder.predict(visual, gripper, gravity)  # warm up the workspaces

    done = threading.Event()
    calls = 0

    def work() -> None:
        nonlocal calls
        start = time.perf_counter()
        while time.perf_counter() - start < 0.3:
            decoder.predict(visual, gripper, gravity)
            calls += 1
        done.set()

    counter = 0
    old = sys.getswitchinterval()
    sys.setswitchinterval(2.0)
    try:
        worker = threading.Thread(target=work)
        worker.start()
        while not done.is_set():
            counter += 1
            time.sleep(1e-4)
        worker.join()
    finally:
        sys.setswitchinterval(old)
    assert calls >= 1
    assert counter > 20, (counter, calls)

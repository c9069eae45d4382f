"""zerotouch.distributed on a local Ray (2 CPUs): equal to one local pass, bit for bit."""

from __future__ import annotations

import json
import time

import numpy as np
import pyarrow.parquet as pq
import pytest
import ray  # the ``ray`` extra is part of the test extra: a missing install fails, never skips

import zerotouch
from zerotouch.datasets import load_lerobot
from zerotouch.data import bundled_model_dir


@pytest.fixture(scope="module")
def cluster():
    t0 = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, ignore_reinit_error=True)
    print(f"ray.init: {time.perf_counter() - t0:.1f} s")
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    from zerotouch.datasets.generator import GeneratorConfig, episode_specs, generate_dataset

    root = tmp_path_factory.mktemp("dist") / "sim"
    generate_dataset(root, episode_specs(2, 1, 1, seed=5), GeneratorConfig(image_size=16, settle_frames=4, lift_hold_frames=1), progress=False)
    # two data files, the cut inside an episode
    path = root / "data/chunk-000/file-000.parquet"
    table = pq.read_table(path)
    path.unlink()
    pq.write_table(table.slice(0, 90), path)
    pq.write_table(table.slice(90), root / "data/chunk-000/file-001.parquet")
    return root


def _local(root, ckpt):
    from zerotouch import labels as zl
    from zerotouch.encoders import bundled_encoder
    from zerotouch.report import evaluate_split
    from zerotouch.training import fstar_targets

    ds = load_lerobot(root)
    dec = zerotouch.ContactDecoder.load(str(ckpt))
    pred = dec.predict(bundled_encoder(num_threads=1)(ds.images()), ds.gripper, ds.gravity)
    fstar, _, _ = fstar_targets(ds)
    return evaluate_split(ds.episode_index, wrench_pred=np.asarray(pred.wrench), wrench_target=ds.wrench,
                          fstar_pred=np.asarray(pred.fstar), fstar_reference=fstar,
                          eligible=zl.precontact_mask(ds.fz, ds.episode_index))


@pytest.mark.parametrize("blocks", [None, 5])
def test_ray_evaluation_equals_one_local_pass(cluster, sim, blocks) -> None:
    from zerotouch.distributed import evaluate_dataset_ray

    ckpt = zerotouch.default_checkpoint_path("full")
    local = _local(sim, ckpt)
    t0 = time.perf_counter()
    dist = evaluate_dataset_ray(sim, ckpt, blocks=blocks, encoder=bundled_model_dir() / "encoder")
    print(f"ray evaluation ({blocks} blocks): {time.perf_counter() - t0:.1f} s")
    assert dist.aggregates() == local.aggregates()  # exact equality, every metric
    assert dist.aggregates()["Fz"] > 0 and np.isfinite(dist.aggregates()["fstar_mae"])
    lw, dw = local.wrench.to_pandas(), dist.wrench.to_pandas()
    assert lw.equals(dw)
    assert local.fstar_errors == dist.fstar_errors and local.fstar.to_pandas().equals(dist.fstar.to_pandas())


def test_ray_benchmark_trials_equal_local(cluster) -> None:
    from zerotouch.distributed import run_grasp_benchmark_ray
    from zerotouch.sim.benchmark import run_grasp_benchmark

    kw = {"conditions": ["unseen_object"], "methods": ["binary"], "trials": 2, "seed": 3, "fixed_force": -4.0}
    local = run_grasp_benchmark(workers=1, progress=False, **kw)
    dist = run_grasp_benchmark_ray(**kw)
    def summaries(res):  # every field but the wall time; NaN compares equal via JSON
        return [json.dumps({k: v for k, v in t.summary().items() if k != "wall_time"}) for t in res.trials]

    assert summaries(dist) == summaries(local)
    assert json.dumps(dist.table()) == json.dumps(local.table())

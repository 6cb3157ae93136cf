"""Sweep engine: grids, checkpoint/resume after a crash, local processes and a real Dask cluster agree exactly."""

from __future__ import annotations

import functools
import json

import numpy as np
import pytest

import terrafollow.tuning.step

from terrafollow.errors import ConfigurationError, TerrafollowError
from terrafollow.tuning.sweep import Checkpoint, Grid, config_key, fingerprint, float_range, run_sweep
from terrafollow.tuning.step import StepSetup, evaluate_step_chunk


def _exact(rows):
    """Rows as text: equal text means bit-identical floats (NaN included, which == would not match)."""
    return json.dumps(rows)


def test_float_range_is_the_papers_grid():
    values = float_range(0.0, 2.0, 0.1)
    assert len(values) == 21
    assert values[3] == 0.3 and values[-1] == 2.0
    grid = Grid.of(kp=values, kd=values)
    assert len(grid) == 441 and grid.shape == (21, 21)
    configs = grid.configs()
    assert configs[0] == {"kp": 0.0, "kd": 0.0} and configs[22] == {"kp": 0.1, "kd": 0.1}


def test_grid_rejects_bad_axes():
    with pytest.raises(ConfigurationError):
        Grid.of(kp=[])
    with pytest.raises(ConfigurationError):
        Grid.of(kp=[1.0, float("nan")])
    with pytest.raises(ConfigurationError):
        float_range(1.0, 0.0, 0.1)


def test_resume_after_crash_gives_the_same_table_with_fewer_evaluations(tmp_path, monkeypatch):
    configs = Grid.of(kp=float_range(0.0, 2.0, 0.25), kd=float_range(0.0, 2.0, 0.5)).configs()  # 45
    reference = run_sweep(evaluate_step_chunk, configs, chunk_size=5, workers=1, progress=False)
    assert reference.evaluated == 45 and reference.resumed == 0

    ckpt = tmp_path / "sweep.jsonl"
    real = terrafollow.tuning.step.step_metrics

    def dying(response, **kw):  # the job is killed while simulating the chunk holding kp = 1.5
        if np.any(response.kp == 1.5):
            raise RuntimeError("simulated crash")
        return real(response, **kw)

    monkeypatch.setattr(terrafollow.tuning.step, "step_metrics", dying)
    with pytest.raises(RuntimeError, match="simulated crash"):
        run_sweep(evaluate_step_chunk, configs, chunk_size=5, workers=1, checkpoint=ckpt, progress=False)
    monkeypatch.setattr(terrafollow.tuning.step, "step_metrics", real)
    saved = Checkpoint(ckpt, fingerprint(evaluate_step_chunk)).load()
    assert 0 < len(saved) < 45
    # a crash in the middle of a write leaves a torn last line; it must not block the resume
    with ckpt.open("a") as fh:
        fh.write('{"key": "{\\"kd\\": 0.0, \\"kp')

    resumed = run_sweep(evaluate_step_chunk, configs, chunk_size=5, workers=1, checkpoint=ckpt, progress=False)
    assert resumed.resumed == len(saved) and resumed.evaluated == 45 - len(saved)
    assert _exact(resumed.rows) == _exact(reference.rows)
    assert run_sweep(evaluate_step_chunk, configs, chunk_size=5, workers=1, checkpoint=ckpt,
                     progress=False).evaluated == 0


def test_checkpoint_of_another_sweep_is_refused(tmp_path):
    ckpt = tmp_path / "s.jsonl"
    configs = [{"kp": 1.0, "kd": 0.5}]
    run_sweep(evaluate_step_chunk, configs, workers=1, checkpoint=ckpt, progress=False)
    other = functools.partial(evaluate_step_chunk, setup=StepSetup(end_m=30.0))
    with pytest.raises(ConfigurationError, match="different sweep"):
        run_sweep(other, configs, workers=1, checkpoint=ckpt, progress=False)


def test_corrupt_checkpoint_names_file_and_line(tmp_path):
    ckpt = tmp_path / "bad.jsonl"
    ckpt.write_text("not json\n" + json.dumps({"key": config_key({"kp": 1.0}), "row": {"kp": 1.0}}) + "\n")
    with pytest.raises(TerrafollowError, match=r"bad.jsonl: line 1"):
        Checkpoint(ckpt).load()


def test_local_processes_match_serial_exactly(tmp_path):
    configs = Grid.of(kp=float_range(0.5, 2.0, 0.5), kd=float_range(0.0, 2.0, 0.5)).configs()  # 20
    serial = run_sweep(evaluate_step_chunk, configs, chunk_size=4, workers=1, progress=False)
    pooled = run_sweep(evaluate_step_chunk, configs, chunk_size=4, workers=2, progress=False,
                       checkpoint=tmp_path / "p.jsonl")
    assert _exact(pooled.rows) == _exact(serial.rows)
    assert len(Checkpoint(tmp_path / "p.jsonl", fingerprint(evaluate_step_chunk)).load()) == 20


@pytest.mark.slow
def test_dask_local_cluster_matches_local_run_exactly():
    distributed = pytest.importorskip("distributed")
    configs = Grid.of(kp=float_range(0.5, 2.0, 0.5), kd=float_range(0.0, 2.0, 0.5)).configs()
    local = run_sweep(evaluate_step_chunk, configs, chunk_size=4, workers=1, progress=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None, worker_dashboard_address=None) as cluster:
        remote = run_sweep(evaluate_step_chunk, configs, chunk_size=4, scheduler=cluster.scheduler_address,
                           progress=False)
    assert _exact(remote.rows) == _exact(local.rows)
    assert remote.evaluated == 20
    assert np.all(np.isfinite(remote.column("kp")))

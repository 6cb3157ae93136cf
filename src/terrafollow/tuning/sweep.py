"""Sweep engine: parameter grids, deterministic chunks, local/Dask execution, checkpoint and resume.

A sweep evaluates a list of configurations (flat ``{name: float}`` dicts) with an *evaluator*:
a picklable callable taking a list of configurations (one chunk) and returning one result dict
per configuration, in order. Evaluators are batched: one chunk is one batched simulation.

Chunks are cut from the full configuration list in a fixed order, so the same sweep produces
the same chunks whether it runs serially, on local processes or on a Dask cluster, and whether
it runs in one go or is resumed; each chunk's rows are appended to the checkpoint in one write
as the chunk completes. Results are therefore bit-identical across backends and resumes.
"""

from __future__ import annotations

import csv
import functools
import hashlib
import itertools
import json
import math
import multiprocessing
import os
import sys
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
from tqdm import tqdm

from terrafollow.errors import ConfigurationError, TerrafollowError

Config = dict[str, float]
Row = dict[str, float]
Evaluator = Callable[[list[Config]], list[Row]]


@dataclass(frozen=True)
class Grid:
    """Cartesian product of named parameter axes; the first axis varies slowest.

    ``axes`` is a tuple of ``(name, values)`` pairs, values as floats in the given order.
    """

    axes: tuple[tuple[str, tuple[float, ...]], ...]

    def __post_init__(self) -> None:
        names = [n for n, _ in self.axes]
        if len(set(names)) != len(names):
            raise ConfigurationError(f"grid axes must have distinct names, got {names}")
        for name, values in self.axes:
            if len(values) == 0:
                raise ConfigurationError(f"grid axis {name!r} has no values")
            if not all(math.isfinite(v) for v in values):
                raise ConfigurationError(f"grid axis {name!r} has non-finite values {values}")

    @classmethod
    def of(cls, **axes: Iterable[float]) -> Grid:
        """``Grid.of(kp=[...], kd=[...])``: axes in keyword order."""
        return cls(tuple((name, tuple(float(v) for v in values)) for name, values in axes.items()))

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(n for n, _ in self.axes)

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(v) for _, v in self.axes)

    def __len__(self) -> int:
        return math.prod(self.shape)

    def configs(self) -> list[Config]:
        """All configurations, first axis slowest (C order, matching ``shape``)."""
        return [dict(zip(self.names, combo)) for combo in itertools.product(*(v for _, v in self.axes))]


def float_range(start: float, stop: float, step: float) -> tuple[float, ...]:
    """Inclusive decimal range, e.g. ``float_range(0, 2, 0.1)`` -> 0.0, 0.1, ..., 2.0 (21 values).

    Values are rounded to 12 significant decimals so that 0.1 * 3 is exactly 0.3 as a user types it.
    """
    if not step > 0 or stop < start:
        raise ConfigurationError(f"range needs step > 0 and stop >= start, got {start}..{stop} step {step}")
    n = int(math.floor((stop - start) / step + 1e-9)) + 1
    return tuple(float(round(start + i * step, 12)) for i in range(n))


def config_key(config: Mapping[str, float]) -> str:
    """Canonical text key of a configuration (sorted names, shortest round-trip floats)."""
    return json.dumps({k: float(config[k]) for k in sorted(config)}, sort_keys=True)


def chunked(configs: Sequence[Config], chunk_size: int) -> list[list[Config]]:
    """Consecutive chunks of at most ``chunk_size`` configurations, in order."""
    if chunk_size < 1:
        raise ConfigurationError(f"chunk size must be >= 1, got {chunk_size}")
    return [list(configs[i:i + chunk_size]) for i in range(0, len(configs), chunk_size)]


class Checkpoint:
    """Append-only JSONL file of finished rows: one line ``{"key": ..., "row": {...}}`` per configuration.

    The first line names the sweep (``{"sweep": fingerprint}``: the evaluator and everything it
    holds fixed, e.g. missions and vehicle), so a checkpoint of another sweep is refused instead of
    silently reused. A chunk's lines are written in one ``write`` and flushed to disk before the
    sweep moves on, so a crash loses at most the chunks in flight. A torn last line (no newline:
    the process died mid-write) is ignored on load and cut off before the next append.
    """

    def __init__(self, path: str | Path, fingerprint: str = "") -> None:
        self.path = Path(path)
        self.fingerprint = hashlib.sha256(fingerprint.encode()).hexdigest()[:16]

    def _complete_bytes(self) -> bytes:
        data = self.path.read_bytes() if self.path.exists() else b""
        return data[: data.rfind(b"\n") + 1]

    def load(self) -> dict[str, Row]:
        """Finished rows by configuration key; empty when the file does not exist."""
        done: dict[str, Row] = {}
        for lineno, line in enumerate(self._complete_bytes().decode().split("\n"), start=1):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
                if lineno == 1 and "sweep" in record:
                    if record["sweep"] != self.fingerprint:
                        raise ConfigurationError(
                            f"{self.path}: checkpoint of a different sweep (other evaluator, missions, vehicle or "
                            f"settings); use another checkpoint file or delete this one")
                    continue
                done[str(record["key"])] = {str(k): v for k, v in record["row"].items()}
            except (json.JSONDecodeError, KeyError, TypeError, AttributeError):
                raise TerrafollowError(f"{self.path}: line {lineno}: not a sweep checkpoint record") from None
        return done

    def append(self, configs: Sequence[Config], rows: Sequence[Row]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        keep = len(self._complete_bytes())
        if self.path.exists() and keep != self.path.stat().st_size:
            os.truncate(self.path, keep)
        text = "" if keep else json.dumps({"sweep": self.fingerprint}) + "\n"
        text += "".join(json.dumps({"key": config_key(c), "row": r}) + "\n" for c, r in zip(configs, rows))
        with self.path.open("a") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())


def fingerprint(evaluate: Evaluator) -> str:
    """Text naming an evaluator and its bound arguments (stable across processes and runs)."""
    if isinstance(evaluate, functools.partial):
        return (f"{fingerprint(evaluate.func)}{evaluate.args!r}"
                f"{sorted(evaluate.keywords.items())!r}")
    return f"{getattr(evaluate, '__module__', '')}.{getattr(evaluate, '__qualname__', repr(evaluate))}"


@dataclass(frozen=True)
class SweepResult:
    """Rows in configuration order (each a dict of the configuration plus the evaluator's outputs).

    ``evaluated`` counts configurations computed by this run, ``resumed`` those read from the checkpoint.
    """

    rows: tuple[Row, ...]
    evaluated: int
    resumed: int

    def column(self, name: str) -> NDArray[np.float64]:
        """One output or parameter as an array (len(rows),)."""
        return np.array([float(r[name]) for r in self.rows])

    def write_csv(self, path: str | Path) -> Path:
        """All rows as CSV with a header; floats in shortest round-trip form."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        names = list(self.rows[0]) if self.rows else []
        with path.open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(names)
            for r in self.rows:
                writer.writerow([repr(float(r[n])) for n in names])
        return path


def default_workers() -> int:
    """Cores this process may use."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def _checked(chunk: list[Config], rows: list[Row]) -> list[Row]:
    if len(rows) != len(chunk):
        raise TerrafollowError(f"sweep evaluator returned {len(rows)} rows for a chunk of {len(chunk)} configurations")
    return [{**c, **{k: float(v) for k, v in r.items()}} for c, r in zip(chunk, rows)]


def run_sweep(evaluate: Evaluator, configs: Sequence[Config], *, chunk_size: int = 64,
              workers: int | None = None, scheduler: str | None = None,
              checkpoint: str | Path | None = None, progress: bool = True,
              desc: str = "sweep") -> SweepResult:
    """Evaluate every configuration, in chunks, and return the rows in configuration order.

    Parameters
    ----------
    evaluate : callable(list of configs) -> list of row dicts, picklable (module-level function
        or ``functools.partial`` of one) when it runs in other processes.
    configs : the configurations; duplicates are evaluated once.
    chunk_size : configurations per call of ``evaluate`` (one batched simulation).
    workers : local processes; default all cores. 1 runs in this process (no pool).
    scheduler : Dask scheduler address (``tcp://host:8786``); when given, chunks run on that
        cluster instead of local processes.
    checkpoint : JSONL file; finished chunks are appended as they complete, and rows already
        in it are not recomputed.
    progress : tqdm bar on stderr.
    """
    unique: dict[str, Config] = {}
    for c in configs:
        unique.setdefault(config_key(c), dict(c))
    ordered = list(unique.values())
    chunks = chunked(ordered, chunk_size)
    store = Checkpoint(checkpoint, fingerprint(evaluate)) if checkpoint is not None else None
    done = store.load() if store is not None else {}
    pending = [ch for ch in chunks if not all(config_key(c) in done for c in ch)]
    resumed = len(ordered) - sum(len(ch) for ch in pending)
    results: dict[str, Row] = {k: done[k] for k in unique if k in done}
    bar = tqdm(total=len(ordered), initial=resumed, desc=desc, unit="cfg", file=sys.stderr,
               disable=not progress, dynamic_ncols=True)

    def finish(chunk: list[Config], rows: list[Row]) -> None:
        rows = _checked(chunk, rows)
        if store is not None:
            store.append(chunk, rows)
        for c, r in zip(chunk, rows):
            results[config_key(c)] = r
        bar.update(len(chunk))

    try:
        if scheduler is not None:
            _run_dask(evaluate, pending, scheduler, finish)
        else:
            n_workers = default_workers() if workers is None else workers
            if n_workers < 1:
                raise ConfigurationError(f"workers must be >= 1, got {workers}")
            if n_workers == 1 or len(pending) <= 1:
                for ch in pending:
                    finish(ch, evaluate(ch))
            else:
                _run_pool(evaluate, pending, n_workers, finish)
    finally:
        bar.close()
    return SweepResult(rows=tuple(results[k] for k in unique), evaluated=sum(len(ch) for ch in pending),
                       resumed=resumed)


def _run_pool(evaluate: Evaluator, chunks: list[list[Config]], n_workers: int,
              finish: Callable[[list[Config], list[Row]], None]) -> None:
    ctx = multiprocessing.get_context("forkserver")
    with ProcessPoolExecutor(max_workers=min(n_workers, len(chunks)), mp_context=ctx) as pool:
        todo = iter(chunks)
        running: dict[Future[list[Row]], list[Config]] = {}
        for ch in itertools.islice(todo, 2 * n_workers):
            running[pool.submit(evaluate, ch)] = ch
        try:
            while running:
                finished, _ = wait(running, return_when=FIRST_COMPLETED)
                for fut in finished:
                    ch = running.pop(fut)
                    finish(ch, fut.result())
                    nxt = next(todo, None)
                    if nxt is not None:
                        running[pool.submit(evaluate, nxt)] = nxt
        except BaseException:
            for fut in running:
                fut.cancel()
            raise


def _run_dask(evaluate: Evaluator, chunks: list[list[Config]], scheduler: str,
              finish: Callable[[list[Config], list[Row]], None]) -> None:
    from distributed import Client, as_completed

    try:
        client = Client(scheduler, timeout=30, set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise ConfigurationError(f"cannot reach Dask scheduler {scheduler}: {exc}") from None
    with client:
        futures = [client.submit(evaluate, ch, pure=False) for ch in chunks]
        by_key = {fut.key: ch for fut, ch in zip(futures, chunks)}
        try:
            for fut in as_completed(futures, loop=client.loop):
                finish(by_key[fut.key], fut.result())
        except BaseException:
            client.cancel(futures)
            raise

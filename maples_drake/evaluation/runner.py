"""Runs episodes: in this process, in parallel worker processes, or as tasks on a Ray cluster.

Every episode builds its own diagram in the process that runs it
(:func:`~maples_drake.evaluation.experiments.run_episode`), so workers share nothing. Workers are
*spawned* (not forked: Drake and numba's threads do not survive a fork) and pinned to one BLAS /
numba thread each, and each process warms a controller up once before its first timed episode so
that loading the compiled solver does not land in the per-step timings. A progress bar (tqdm, on
stderr) counts finished episodes.

Ray is optional (``pip install 'maples-drake[ray]'``): ``address`` is passed to ``ray.init`` —
``"local"`` starts a private local instance, ``"auto"`` joins the cluster this machine belongs to,
``"ray://HOST:10001"`` a remote one. The cluster's workers must have maples-drake installed.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

from tqdm import tqdm

from maples_drake.assembly import controller_registry
from maples_drake.base.errors import InputError
from maples_drake.evaluation.experiments import EpisodeResult, EpisodeSpec, run_episode, warm_up

#: One thread per worker process: the episodes are the parallelism.
_THREAD_VARIABLES = (
    "OMP_NUM_THREADS",
    "OPENBLAS_NUM_THREADS",
    "MKL_NUM_THREADS",
    "NUMBA_NUM_THREADS",
)

_warm: set[str] = set()  # controllers already warmed up in this process


def episode_in_worker(spec: EpisodeSpec) -> EpisodeResult:
    """:func:`run_episode`, after warming the controller up once in this process."""
    if spec.controller not in _warm:
        warm_up((spec.controller,), spec.scenario)
        _warm.add(spec.controller)
    return run_episode(spec)


def run_episodes(
    specs: Sequence[EpisodeSpec],
    *,
    workers: int = 1,
    ray_address: str | None = None,
    progress: bool = True,
) -> list[EpisodeResult]:
    """Runs every spec and returns the results in the order of ``specs``.

    Args:
        specs: the episodes.
        workers: worker processes (1: run here, one after another). Ignored with ``ray_address``.
        ray_address: run on Ray at this address instead (see the module docstring).
        progress: show a progress bar over episodes.

    Raises:
        InputError: ``workers < 1``, or ``ray_address`` given and Ray is not installed.
        RuntimeError: an episode failed (naming it; the cause is chained).
    """
    if workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}", source="arguments")
    # Submission order: the slowest controllers first, so that no worker is left with a long tail.
    rank = {spec.controller: controller_registry.cost_rank(spec.controller) for spec in specs}
    order = sorted(range(len(specs)), key=lambda i: (rank[specs[i].controller], i))
    results: list[EpisodeResult | None] = [None] * len(specs)
    with tqdm(total=len(specs), desc="episodes", unit="ep", disable=not progress) as bar:

        def done(index: int, result: EpisodeResult) -> None:
            results[index] = result
            bar.update()

        if ray_address is not None:
            _run_on_ray(specs, order, ray_address, done)
        elif workers == 1:
            for i in order:
                done(i, _guarded(specs[i], episode_in_worker))
        else:
            _run_in_processes(specs, order, workers, done)
    return results  # type: ignore[return-value]  (every slot is filled)


def _guarded(spec: EpisodeSpec, call: Callable[[EpisodeSpec], EpisodeResult]) -> EpisodeResult:
    try:
        return call(spec)
    except Exception as error:
        raise RuntimeError(f"episode {_name(spec)} failed: {error}") from error


def _name(spec: EpisodeSpec) -> str:
    return f"{spec.experiment}/{spec.controller}/{spec.operator_index}"


def _run_in_processes(
    specs: Sequence[EpisodeSpec],
    order: list[int],
    workers: int,
    done: Callable[[int, EpisodeResult], None],
) -> None:
    for name in _THREAD_VARIABLES:  # inherited by the spawned workers
        os.environ.setdefault(name, "1")
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        futures = {pool.submit(episode_in_worker, specs[i]): i for i in order}
        pending = set(futures)
        try:
            while pending:
                finished, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in finished:
                    index = futures[future]
                    try:
                        result = future.result()
                    except Exception as error:
                        raise RuntimeError(
                            f"episode {_name(specs[index])} failed: {error}"
                        ) from error
                    done(index, result)
        except BaseException:
            for future in pending:
                future.cancel()
            raise


def _run_on_ray(
    specs: Sequence[EpisodeSpec],
    order: list[int],
    address: str,
    done: Callable[[int, EpisodeResult], None],
) -> None:
    try:
        import ray
    except ImportError:
        raise InputError(
            "--ray needs Ray; install it with pip install 'maples-drake[ray]'", source="arguments"
        ) from None
    started = not ray.is_initialized()
    if started:
        ray.init(
            address=address,
            include_dashboard=False,
            log_to_driver=False,
            runtime_env={"env_vars": {name: "1" for name in _THREAD_VARIABLES}},
        )
    try:
        task = ray.remote(num_cpus=1)(episode_in_worker)
        pending = {task.remote(specs[i]): i for i in order}
        while pending:
            finished, _ = ray.wait(list(pending), num_returns=1)
            for ref in finished:
                index = pending.pop(ref)
                try:
                    result = ray.get(ref)
                except Exception as error:
                    raise RuntimeError(
                        f"episode {_name(specs[index])} failed on Ray: {error}"
                    ) from error
                done(index, result)
    finally:
        if started:
            ray.shutdown()

"""Scoring a run's clips in parallel: worker processes on this machine, or tasks on a Ray cluster.

The unit of work is one clip: a worker scores the trackers still pending on it (and the ground truth) with
:func:`jlm_env.evaluation.harness.score_clip`, the function a serial run calls, and sends the
ClipEvaluations back. The parent alone writes the run folder, each result atomically as it arrives (an
interrupted run resumes with the missing clips only), and puts them in the clips' order, so metrics.json is
the serial run's but for ``created`` and the wall-clock ``timings_s`` (docs/parallel.md).

A worker builds the trackers once (from their specs and weight files, with
:func:`jlm_env.trackers.make_tracker`; tracker objects are sent pickled) and runs one compute thread, so that
N workers on N cores do not oversubscribe them. Longest clips go first, for an even finish.

Backends: ``process`` (:class:`ProcessPool`, ``concurrent.futures`` with spawned processes) and ``ray``
(:class:`RayPool`; Ray is an optional dependency, imported only here and only when it is used).
"""

from __future__ import annotations

import logging
import os
import pickle
import signal
import sys
import uuid
from collections.abc import Generator, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from jlm_env.evaluation import harness
from jlm_env.evaluation.results import ClipEvaluation
from jlm_env.motion import MotionClip
from jlm_env.trackers import make_tracker

BACKENDS: tuple[str, ...] = ("process", "ray")
RAY_INSTALL = "pip install 'jlm-env[ray]'"
#: Compute libraries' thread counts, set to 1 in a worker before they are imported.
THREAD_VARIABLES: tuple[str, ...] = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")

Job = tuple[MotionClip, list[str]]  # a clip and the names still to score on it


@dataclass(frozen=True)
class TrackerSetup:
    """How a worker builds a run's trackers and physics judge: ``sources`` maps each name to its spec
    (rebuilt with ``weights``, ``device`` and ``bf16`` as the parent built it) or to a tracker object (sent
    pickled). ``token`` tells a worker that it has already built this setup."""

    sources: Mapping[str, Any]
    weights: Mapping[str, str] = field(default_factory=dict)
    device: str = "cpu"
    bf16: bool = False
    token: str = field(default_factory=lambda: uuid.uuid4().hex)

    def check_sendable(self) -> None:
        """An error naming a tracker object that cannot be pickled for the workers."""
        for name, source in self.sources.items():
            if isinstance(source, str):
                continue
            try:
                pickle.dumps(source)
            except Exception as err:  # noqa: BLE001 - whatever pickling raises, the fix is the same
                raise ValueError(
                    f"tracker {name!r} is an object that cannot be sent to worker processes ({err}); "
                    "name it by a spec (package.module:NAME) or evaluate with one worker"
                ) from None

    def build(self) -> dict[str, Any]:
        return {
            name: make_tracker(source, weights=self.weights.get(name), device=self.device, bf16=self.bf16)
            if isinstance(source, str)
            else source
            for name, source in self.sources.items()
        }


# ------------------------------------------------------------------------------------ in a worker

_BUILT: dict[str, tuple[dict[str, Any], harness.PhysicsJudge]] = {}


def one_thread() -> None:
    """One compute thread in this process: the variables torch, MKL and OpenBLAS read when they load, and
    torch's own setting if it is already loaded (without importing it: the core is torch-free)."""
    for var in THREAD_VARIABLES:
        os.environ[var] = "1"
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)


def _init_process_worker() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle: it stops the workers
    one_thread()


def score_job(
    setup: TrackerSetup, clip: MotionClip, names: list[str], scoring: harness.ClipScoring, physics: bool
) -> list[ClipEvaluation]:
    """One clip in a worker: :func:`~jlm_env.evaluation.harness.score_clip` with this process's trackers
    and judge, built on its first clip of the setup."""
    if setup.token not in _BUILT:
        one_thread()
        _BUILT.clear()
        _BUILT[setup.token] = (setup.build(), harness.PhysicsJudge())
    trackers, judge = _BUILT[setup.token]
    return list(harness.score_clip(trackers, clip, names, scoring, judge if physics else None))


def longest_first(jobs: Sequence[Job]) -> list[Job]:
    """Jobs by decreasing work (frames times names; ties in their order), so no long clip starts last."""
    return sorted(jobs, key=lambda job: -len(job[0]) * len(job[1]))


# ---------------------------------------------------------------------------------------- backends


@dataclass(frozen=True)
class ProcessPool:
    """``workers`` processes of this machine (spawned: no state is inherited from the parent)."""

    setup: TrackerSetup
    workers: int

    def __call__(
        self, jobs: Sequence[Job], scoring: harness.ClipScoring, physics: bool
    ) -> Generator[ClipEvaluation, None, None]:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        if not jobs:
            return
        pool = ProcessPoolExecutor(
            max_workers=min(self.workers, len(jobs)),
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_init_process_worker,
        )
        try:
            futures = [
                pool.submit(score_job, self.setup, clip, names, scoring, physics)
                for clip, names in longest_first(jobs)
            ]
            for future in as_completed(futures):
                yield from future.result()  # a worker's exception is raised here as it was raised there
        except BaseException:
            # Stop now rather than after the running clips (no public way before Python 3.14's
            # terminate_workers); their results are not wanted.
            for process in list((getattr(pool, "_processes", None) or {}).values()):
                process.terminate()
            raise
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


#: Read when Ray is imported: false, a Ray node advertises and listens on the loopback interface only
#: (Ray's switch for single-machine platforms), not on the machine's network address.
RAY_LOOPBACK = ("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")


def import_ray(local: bool = False) -> Any:
    """The ``ray`` module, or a one-line error naming the extra to install. ``local``: a cluster will be
    started for this run alone, on the loopback interface (unless Ray was imported already or the
    variable of :data:`RAY_LOOPBACK` is set)."""
    if local and "ray" not in sys.modules:
        os.environ.setdefault(*RAY_LOOPBACK)
    try:
        import ray
    except ImportError:
        raise ValueError(f"--backend ray needs Ray, an optional dependency: {RAY_INSTALL}") from None
    return ray


@dataclass(frozen=True)
class RayPool:
    """Tasks on a Ray cluster: the one at ``address`` (``auto``: the one this machine belongs to), else an
    already initialised one, else a local one of ``workers`` CPUs started for the run (on the loopback
    interface, :func:`import_ray`) and shut down after it. At most twice the cluster's CPUs of clips are
    queued at a time; each task takes one CPU. A cluster's nodes need jlm-env (and any plugin tracker)
    installed and the weight files at the same paths; the clips are sent from here."""

    setup: TrackerSetup
    workers: int
    address: str | None = None

    def _connect(self, ray: Any) -> bool:
        """Connect or start; True when this run started the cluster (and must shut it down)."""
        if ray.is_initialized():
            return False
        one_cpu = {var: "1" for var in THREAD_VARIABLES}
        if self.address:
            ray.init(address=self.address, logging_level=logging.WARNING, runtime_env={"env_vars": one_cpu})
            return True
        path = os.pathsep.join(p for p in sys.path if p)  # a local worker imports what this process can
        ray.init(
            num_cpus=self.workers,
            include_dashboard=False,
            logging_level=logging.WARNING,
            runtime_env={"env_vars": {**one_cpu, "PYTHONPATH": path}},
        )
        return True

    def __call__(
        self, jobs: Sequence[Job], scoring: harness.ClipScoring, physics: bool
    ) -> Generator[ClipEvaluation, None, None]:
        if not jobs:
            return
        ray = import_ray(local=not self.address)
        started = self._connect(ray)
        pending: dict[Any, str] = {}
        try:
            task = ray.remote(num_cpus=1, max_retries=0)(score_job)
            setup, scoring_ref = ray.put(self.setup), ray.put(scoring)
            queue = longest_first(jobs)
            limit = 2 * max(1, int(ray.cluster_resources().get("CPU", self.workers)))
            while queue or pending:
                while queue and len(pending) < limit:
                    clip, names = queue.pop(0)
                    pending[task.remote(setup, clip, names, scoring_ref, physics)] = clip.clip_id
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    del pending[ref]
                    try:
                        evaluations = ray.get(ref)
                    except ray.exceptions.RayTaskError as err:  # the tracker's own error, as a serial run
                        raise err.cause from err
                    yield from evaluations
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)
            if started:
                ray.shutdown()


def make_pool(
    backend: str, workers: int, setup: TrackerSetup, ray_address: str | None = None
) -> harness.ClipPool | None:
    """The pool of ``backend`` with ``workers`` workers (0: one per CPU), or None for a serial run (one
    process worker)."""
    check_backend(backend, workers, ray_address)
    workers = workers or os.cpu_count() or 1
    if backend == "process" and workers == 1:
        return None
    setup.check_sendable()
    return RayPool(setup, workers, ray_address) if backend == "ray" else ProcessPool(setup, workers)


def check_backend(backend: str, workers: int, ray_address: str | None = None) -> None:
    """A usable choice, or a one-line error (Ray missing: the extra to install)."""
    if backend not in BACKENDS:
        raise ValueError(f"--backend must be one of {BACKENDS}, got {backend!r}")
    if workers < 0:
        raise ValueError(f"--workers must be 0 (one per CPU) or more, got {workers}")
    if ray_address and backend != "ray":
        raise ValueError("--ray-address needs --backend ray")
    if backend == "ray":
        import_ray(local=not ray_address)

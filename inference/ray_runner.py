"""Shards on Ray: actors that load the model once and correct the shards they are handed.

    runner = RayRunner(RayOptions(address=None, workers=2))   # None: a local Ray on this machine's cores
    result = correct_batch(jobs, runner, settings)             # (inference.batch)
    runner.close()

Ray is an optional extra (`pip install 'hybrid-rig[ray]'`). Each worker is an actor with
`cpus_per_worker` CPUs (and `gpus_per_worker` GPUs: then it runs the model on CUDA) that reads its
shard's frames and events from the session itself, so sessions must sit on storage every node
sees. Each worker gets one shard at a time (a fast worker takes more). A worker that dies is
restarted by Ray and its shard retried (`max_restarts`, `max_task_retries`); a shard that still
fails, or fails on bad input, comes back as its error and the driver reports it by name.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

from drivers.errors import RigError
from inference.plan import CorrectionPlan

__all__ = ["RayOptions", "RayRunner", "ray_available"]


def ray_available() -> bool:
    try:
        import ray  # noqa: F401
    except ImportError:
        return False
    return True


@dataclass(frozen=True)
class RayOptions:
    address: str | None = None  # None: start a local Ray instance; "auto" or "HOST:PORT": join a cluster
    workers: int | None = None  # None: one per `cpus_per_worker` CPUs (or GPUs) the cluster has
    cpus_per_worker: int = 1
    gpus_per_worker: float = 0.0
    model: str | None = None  # None: the bundled model
    retries: int = 2  # restarts of a dead worker, and retries of its shard


class _Worker:
    """A Ray actor's state: one loaded model."""

    def __init__(self, model: str | None, device: str, threads: int) -> None:
        import torch

        from inference.unroller import Unroller

        torch.set_num_threads(max(threads, 1))
        self.unroller = Unroller.load(model, device=device)

    def run(self, shard: CorrectionPlan, tile: int | None) -> list:
        from inference.batch import correct_shard

        return correct_shard(self.unroller, shard, tile)


class RayRunner:
    def __init__(self, options: RayOptions = RayOptions()) -> None:  # noqa: B008 - frozen
        import ray

        from inference.unroller import BUNDLED_MODEL, Unroller

        self.options = options
        self.device = "cuda" if options.gpus_per_worker > 0 else "cpu"
        self.model = str(options.model or BUNDLED_MODEL)
        Unroller.load(options.model)  # refuse a broken model here, before any worker starts
        self._started_here = not ray.is_initialized()
        if self._started_here:
            _connect(options.address)
        workers = options.workers or self._fitting_workers()
        remote = ray.remote(num_cpus=options.cpus_per_worker, num_gpus=options.gpus_per_worker,
                            max_restarts=options.retries, max_task_retries=options.retries)(_Worker)
        self.workers = [remote.remote(options.model, self.device, options.cpus_per_worker) for _ in range(workers)]
        self.description = f"on Ray, {workers} workers ({ray.get_runtime_context().gcs_address})"

    def _fitting_workers(self) -> int:
        import ray

        resources = ray.cluster_resources()
        if self.options.gpus_per_worker > 0:
            return max(int(resources.get("GPU", 0) // self.options.gpus_per_worker), 1)
        return max(int(resources.get("CPU", 1) // self.options.cpus_per_worker), 1)

    def run(self, shards: list[CorrectionPlan], tile: int | None) -> Iterator[tuple[int, list | Exception]]:
        """(position in `shards`, its results or its error), as shards finish; one shard per worker at a time."""
        import ray

        waiting = list(range(len(shards)))[::-1]
        running = {}
        for worker in self.workers:
            if waiting:
                k = waiting.pop()
                running[worker.run.remote(shards[k], tile)] = (k, worker)
        while running:
            [ready], _ = ray.wait(list(running), num_returns=1)
            k, worker = running.pop(ready)
            try:
                outcome = ray.get(ready)
            except (ray.exceptions.RayError, RigError) as error:
                outcome = _cause(error)
            if waiting:
                nxt = waiting.pop()
                running[worker.run.remote(shards[nxt], tile)] = (nxt, worker)
            yield k, outcome

    def close(self) -> None:
        import ray

        for worker in self.workers:
            ray.kill(worker)
        if self._started_here:
            ray.shutdown()


def _connect(address: str | None) -> None:
    """Start a local Ray (no address) or join the cluster at `address`; a one-line error if it cannot."""
    import ray

    if address and address != "auto":
        _check_reachable(address)
    try:
        ray.init(address=address, include_dashboard=False, log_to_driver=False, configure_logging=False)
    except (ConnectionError, RuntimeError, ValueError) as error:
        where = f"the Ray cluster at {address}" if address else "a local Ray instance"
        first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise RigError(f"cannot reach {where}: {first}") from None


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Fail fast on an address nothing listens at: Ray itself retries a dead one for minutes."""
    import socket

    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise RigError(f"--ray {address}: expected HOST:PORT (the head node's GCS port, 6379 by default) or auto")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as error:
        raise RigError(f"cannot reach the Ray cluster at {address}: {error.strerror or error}") from None


def _cause(error: Exception) -> Exception:
    """The worker's own exception when Ray wraps one (a shard's bad input), else Ray's (a dead worker)."""
    import ray

    if isinstance(error, ray.exceptions.RayTaskError):
        cause = getattr(error, "cause", None)
        if isinstance(cause, Exception):
            return cause
    return error

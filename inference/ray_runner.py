"""Shards on Ray: actors that load the model once and correct the shards they are handed.

    runner = RayRunner(RayOptions(address=None, workers=2))   # None: a local Ray on this machine's cores
    result = correct_batch(jobs, runner, settings)             # (inference.batch, the one driver)
    runner.close()

Ray is an optional extra (`pip install 'hybrid-rig[ray]'`). Each worker is an actor with
`cpus_per_worker` CPUs (and `gpus_per_worker` GPUs: then it runs the model on CUDA) that reads its
shard's frames and events from the session itself, so sessions must sit on storage every node
sees. Each worker gets one shard at a time (a fast worker takes more). A worker that dies is
restarted by Ray and its shard retried (`max_restarts`, `max_task_retries`); a shard that still
fails, or fails on bad input, comes back as its error and the driver reports it by name. The model is
loaded once in each worker and never in the driver's process: the runner waits until every worker has
loaded it, so a broken model is refused before any session is read.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

from drivers.errors import RigError, first_line
from inference.batch import ShardOutput
from inference.plan import CorrectionPlan

__all__ = ["RayAddressError", "RayOptions", "RayRunner", "ray_available"]


class RayAddressError(RigError):
    """A cluster address that is neither HOST:PORT nor auto; carries the address (a command names its flag)."""

    def __init__(self, address: str, problem: str) -> None:
        self.address, self.problem = address, problem
        super().__init__(f"Ray address {address!r}: {problem}")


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
    """A Ray actor's state: the model, loaded once when the actor starts (or why it could not be)."""

    def __init__(self, model: str | None, device: str, threads: int) -> None:
        import torch

        from inference.unroller import Unroller

        torch.set_num_threads(max(threads, 1))
        self.unroller, self.error = None, None
        try:
            self.unroller = Unroller.load(model, device=device)
        except RigError as error:  # kept for `ready`: an actor that dies in __init__ loses its exception
            self.error = error

    def ready(self) -> str:
        """The loaded model's path; raises the error that kept it from loading."""
        if self.error is not None:
            raise self.error
        return self.unroller.source

    def run(self, shard: CorrectionPlan, tile: int | None) -> list:
        from inference.batch import correct_shard

        if self.error is not None:
            raise self.error
        return correct_shard(self.unroller, shard, tile)


class RayRunner:
    """A `Runner` (inference.batch) on Ray workers, each with the model loaded once.

    Raises:
        RayAddressError: `address` is neither HOST:PORT nor auto.
        RigError: no Ray cluster at the address; or a worker cannot load the model (its `ModelError`).
    """

    def __init__(self, options: RayOptions = RayOptions()) -> None:  # noqa: B008 - frozen
        import ray

        from inference.unroller import BUNDLED_MODEL

        self.options = options
        self.device = "cuda" if options.gpus_per_worker > 0 else "cpu"
        self.model = str(options.model or BUNDLED_MODEL)
        self._started_here = not ray.is_initialized()
        if self._started_here:
            _connect(options.address)
        self.workers = []
        try:
            self._start_workers(options.workers or self._fitting_workers())
        except BaseException:
            self.close()
            raise
        self.description = f"on Ray, {len(self.workers)} workers ({ray.get_runtime_context().gcs_address})"

    def _start_workers(self, count: int) -> None:
        """`count` workers, each with the model loaded (a load error is raised as it is)."""
        import ray

        options = self.options
        remote = ray.remote(num_cpus=options.cpus_per_worker, num_gpus=options.gpus_per_worker,
                            max_restarts=options.retries, max_task_retries=options.retries)(_Worker)
        self.workers = [remote.remote(options.model, self.device, options.cpus_per_worker) for _ in range(count)]
        try:
            ray.get([worker.ready.remote() for worker in self.workers])
        except (ray.exceptions.RayError, RigError) as error:
            cause = _cause(error)
            if isinstance(cause, RigError):  # the model's own error, as in-process
                raise cause from None
            raise RigError(f"a Ray worker could not start: {first_line(cause)}") from None

    def _fitting_workers(self) -> int:
        import ray

        resources = ray.cluster_resources()
        if self.options.gpus_per_worker > 0:
            return max(int(resources.get("GPU", 0) // self.options.gpus_per_worker), 1)
        return max(int(resources.get("CPU", 1) // self.options.cpus_per_worker), 1)

    def run(self, shards: list[CorrectionPlan], tile: int | None) -> Iterator[ShardOutput]:
        """Each shard whole (or its error), as shards finish; one shard per worker at a time."""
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
                outcome = ShardOutput(k, tuple(ray.get(ready)))
            except (ray.exceptions.RayError, RigError) as error:
                outcome = ShardOutput(k, error=_cause(error))
            if waiting:
                nxt = waiting.pop()
                running[worker.run.remote(shards[nxt], tile)] = (nxt, worker)
            yield outcome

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
        raise RigError(f"cannot reach {where}: {first_line(error)}") from None


def _check_reachable(address: str, timeout_s: float = 5.0) -> None:
    """Fail fast on an address nothing listens at: Ray itself retries a dead one for minutes."""
    import socket

    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not host or not port.isdigit():
        raise RayAddressError(address, "expected HOST:PORT (the head node's GCS port, 6379 by default) or auto")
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

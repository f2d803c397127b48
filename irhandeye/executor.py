"""Map a function over tasks on local processes or a Ray cluster; results in task order.

One small engine for every batch of independent jobs (the trials of
``handeye simulate``, a fleet's sessions to replay)::

    from irhandeye.executor import map_tasks
    results = map_tasks(run_trial, tasks, executor="local", jobs=2)

* ``fn`` must be a module-level function (picklable) and each task and result
  picklable; ``fn`` should depend only on its task (seed it from the task, not
  from the worker), so that the results are the same whatever the executor,
  the number of workers or the order in which they finish.
* ``executor="local"``: ``jobs == 1`` runs in this process (no pickling);
  otherwise a ``multiprocessing`` pool of ``jobs`` processes (fork on Linux).
* ``executor="ray"``: Ray tasks (``pip install 'handeye[ray]'``). Without
  ``address`` a local Ray instance is started for the call (``jobs`` CPUs,
  default all) and shut down after; ``address`` is Ray's own
  (``"auto"``, ``"ray://host:10001"``, ``"host:6379"``). ``jobs`` bounds the
  tasks in flight (0: no bound). A Ray already initialised by the caller
  (``ray.init``) is used as it is and left running. The workers must be able to
  import the module of ``fn`` (the same installed ``handeye`` on every node,
  or a Ray ``runtime_env``).
* ``weights`` (optional, one number per task): heavy tasks are submitted
  first, so that the workers finish together; the results stay in task order.
* ``on_result(done, total)`` is called in the caller's process after each
  result arrives (progress lines).
"""

from __future__ import annotations

import sys
from typing import Callable, Sequence

from irhandeye.calib.errors import HandeyeError
from irhandeye.vision.track import default_jobs  # the CPUs this process may use (one home)

__all__ = ["EXECUTORS", "map_tasks", "default_jobs"]

EXECUTORS = ("local", "ray")


def _call(args):
    fn, k, task = args
    return k, fn(task)


def map_tasks(fn: Callable, tasks: Sequence, *, executor: str = "local", jobs: int = 0,
              address: str | None = None, weights: Sequence[float] | None = None,
              on_result: Callable[[int, int], None] | None = None) -> list:
    """``[fn(t) for t in tasks]``, computed by ``executor`` with ``jobs`` workers (see the module docstring).

    Parameters
    ----------
    fn : callable
        Module-level function of one task.
    tasks : sequence
        Picklable tasks.
    executor : {"local", "ray"}
    jobs : int
        Workers (local processes, or CPUs of a local Ray instance, or tasks in
        flight on a Ray cluster); 0 = all CPUs here (no bound on a cluster).
    address : str, optional
        Ray cluster address (``executor="ray"`` only).
    weights : sequence of float, optional
        Relative cost per task: heavier ones are submitted first.
    on_result : callable, optional
        ``on_result(done, total)`` after each result.

    Returns
    -------
    list
        ``fn(task)`` for each task, in the order of ``tasks``.

    Raises
    ------
    HandeyeError
        Unknown executor, negative ``jobs``, ``address`` without Ray, Ray not
        installed or not reachable.
    """
    if executor not in EXECUTORS:
        raise HandeyeError(f"executor: expected one of {', '.join(EXECUTORS)}, got {executor!r}")
    if not isinstance(jobs, int) or jobs < 0:
        raise HandeyeError(f"jobs: expected an integer >= 0, got {jobs!r}")
    if address is not None and executor != "ray":
        raise HandeyeError("address: only with executor 'ray'")
    tasks = list(tasks)
    n = len(tasks)
    if weights is not None and len(weights) != n:
        raise HandeyeError(f"weights: expected {n} values, got {len(weights)}")
    order = list(range(n))
    if weights is not None:
        order.sort(key=lambda k: -float(weights[k]))       # stable: equal weights keep task order
    results = [None] * n
    done = 0

    def got(k, r):
        nonlocal done
        results[k] = r
        done += 1
        if on_result is not None:
            on_result(done, n)

    if n == 0:
        return results
    if executor == "local":
        workers = min(jobs or default_jobs(), n)
        if workers == 1:
            for k in order:
                got(k, fn(tasks[k]))
            return results
        import multiprocessing as mp

        ctx = mp.get_context("spawn" if sys.platform == "darwin" else "fork")
        with ctx.Pool(workers) as pool:
            for k, r in pool.imap_unordered(_call, [(fn, k, tasks[k]) for k in order], chunksize=1):
                got(k, r)
        return results
    _map_ray(fn, tasks, order, jobs, address, got)
    return results


def _call_ray(fn, k, task):
    return k, fn(task)


def _map_ray(fn, tasks, order, jobs, address, got) -> None:
    try:
        import ray
    except ImportError as exc:
        raise HandeyeError("executor 'ray': Ray is not installed (pip install 'handeye[ray]')") from exc
    started = False
    if not ray.is_initialized():
        kwargs = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
        if address is None:
            kwargs["num_cpus"] = jobs or default_jobs()
        try:
            ray.init(address=address, **kwargs)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            raise HandeyeError(f"executor 'ray': cannot connect to {address or 'a local instance'}: "
                               f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from exc
        started = True
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(_call_ray)
        limit = jobs or len(order)
        fn_ref = ray.put(fn)
        pending = list(order)
        in_flight = []
        while pending or in_flight:
            while pending and len(in_flight) < limit:
                k = pending.pop(0)
                in_flight.append(remote.remote(fn_ref, k, tasks[k]))
            ready, in_flight = ray.wait(in_flight, num_returns=1)
            for ref in ready:
                k, r = ray.get(ref)
                got(k, r)
    finally:
        if started:
            ray.shutdown()

"""Run independent tasks in-process, on a local process pool or on a Dask cluster, results in
task order (so a study's output does not depend on which executor ran it)."""

import concurrent.futures as cf
import hashlib
import os

import numpy as np

__all__ = ["execute"]


def execute(fn, tasks, *, jobs=None, scheduler=None, progress=None, label=""):
    """Run ``fn`` over ``tasks``; the results in task order.

    Parameters
    ----------
    fn : callable
        A module-level function of one task (it pickles).
    tasks : iterable
    jobs : int, optional
        ``1``: in this process; else a ProcessPoolExecutor with ``jobs`` workers (default the
        number of cores), never more than there are tasks.
    scheduler : str or distributed.Client, optional
        A Dask distributed scheduler address (``tcp://host:8786``) or a client.
    progress : Progress, optional
        Told of every finished task.
    label : str
        What the tasks are, for the progress lines and the Dask keys.

    Returns
    -------
    list
        ``fn(task)`` per task.

    Raises
    ------
    OSError
        ``scheduler`` given without dask[distributed] installed.
    """
    tasks = list(tasks)
    if not tasks:
        return []
    if progress is not None:
        progress.reset()
    if scheduler is not None:
        return _on_dask(fn, tasks, scheduler, progress, label)
    results = [None] * len(tasks)
    if jobs == 1 or len(tasks) == 1:
        for i, t in enumerate(tasks):
            results[i] = fn(t)
            _tick(progress, i + 1, len(tasks), label)
        return results
    # never more workers than tasks: each one costs a process start and its imports
    with cf.ProcessPoolExecutor(max_workers=min(jobs or os.cpu_count() or 1, len(tasks))) as ex:
        futs = {ex.submit(fn, t): i for i, t in enumerate(tasks)}
        for done, fut in enumerate(cf.as_completed(futs), 1):
            results[futs[fut]] = fut.result()
            _tick(progress, done, len(tasks), label)
    return results


def _tick(progress, done, total, label):
    if progress is not None:
        progress.update(done, total, label)


def _on_dask(fn, tasks, scheduler, progress, label):
    try:
        # optional dependency, only for --scheduler
        from distributed import Client, as_completed
    except ImportError:
        raise OSError("--scheduler needs dask[distributed]: pip install "
                      "'dask[distributed]'") from None
    results = [None] * len(tasks)
    own = not hasattr(scheduler, "submit")
    client = Client(scheduler, set_as_default=False) if own else scheduler
    try:
        futures = [client.submit(fn, t, key=f"swarmpid-{label}-{i}-{_task_key(t)}",
                                 pure=False) for i, t in enumerate(tasks)]
        index = {f.key: i for i, f in enumerate(futures)}
        for done, fut in enumerate(as_completed(futures, loop=client.loop), 1):
            results[index[fut.key]] = fut.result()
            _tick(progress, done, len(tasks), label)
    finally:
        if own:
            client.close()
    return results


def _task_key(task):
    return hashlib.sha1(repr([x for x in task if not isinstance(x, np.ndarray)])
                        .encode()).hexdigest()[:12]

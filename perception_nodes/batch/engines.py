"""Running a batch: which bags need work, the engine that runs their tasks, the index kept current.

- local (default, no Ray): `workers` processes of this machine (spawned), each loading the networks once
  and taking one bag after another; a worker that dies (a crash, the OOM killer) fails its bag alone and a
  new one takes its place.
- ray: each bag a Ray task (1 CPU, no retry) on a local Ray started for the run (`workers` CPUs, a small
  object store, no dashboard; shut down after) or on the running cluster at `address` (its CPUs, or
  `workers` tasks at a time). Ray's workers live on too, so each loads the networks once. On a cluster the
  bags and --out must be on a file system every node mounts at the same path, and roadsense installed there.
Both give the same results.mcap bytes: a task's output depends on its bag and the configuration alone
(batch.task). After each bag, <out>/batch.json and batch.csv are rewritten: a killed run leaves an index
of what was done and what was pending, and the next run skips what is complete (batch.task.is_done).
"""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any, Callable

from perception_nodes.batch.index import ProgressDisplay, find_bags, output_names, write_index
from perception_nodes.batch.task import Settings, config_hash, is_done, process_bag, read_progress, record_of

from perception_nodes.batch import ENGINES  # noqa: E402
RAY_INSTALL = ("--engine ray needs Ray, an optional dependency: `.venv/bin/pip install -r requirements/ray.txt` "
               "(or `pip install -e .[ray]`)")
RAY_OBJECT_STORE_BYTES = 100 * 1024 * 1024  # a local Ray's object store: the tasks pass only small summaries
TICK_S = 0.5
Job = tuple[Path, Path]  # (bag, its output folder)


def run_batch(inputs: list[str | Path], out: str | Path, engine: str = "local", address: str = "",
              workers: int = 0, topic: str = "", graph: str | Path = "", timings: bool = False,
              force: bool = False, display: ProgressDisplay | None = None,
              on_record: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Process every bag of `inputs` not already done into `out`; the index (as batch.json holds it)."""
    from perception_nodes.commands.launch import resolve_graph_path

    if engine not in ENGINES:
        raise ValueError(f"unknown engine '{engine}' (choose {', '.join(ENGINES)})")
    if engine == "ray":
        _import_ray()
    bags = find_bags(inputs)
    names = output_names(bags)
    out = Path(out).expanduser().resolve()
    out.mkdir(parents=True, exist_ok=True)
    settings = Settings(graph=str(resolve_graph_path(str(graph or "full.yaml"))), topic=topic, timings=timings)
    settings = Settings(**{**settings.__dict__, "config_hash": config_hash(settings)})
    records: dict[Path, dict[str, Any]] = {}
    jobs: list[Job] = []
    for bag in bags:
        earlier = None if force else is_done(bag, out / names[bag], settings.config_hash)
        if earlier is not None:
            records[bag] = {**record_of(earlier), "skipped": True}
        else:
            records[bag] = {"bag": str(bag), "name": names[bag], "status": "pending", "frames": 0}
            jobs.append((bag, out / names[bag]))
    workers = max(1, workers or (os.cpu_count() or 1)) if engine == "local" or not address else workers
    header = {"format": "roadsense-batch-index/1", "engine": engine, "address": address, "workers": workers,
              "graph": settings.graph, "topic": topic, "timings": timings, "config_hash": settings.config_hash}
    write_index(out, list(records.values()), header)
    display = display or ProgressDisplay(len(bags), len(bags) - len(jobs))
    started = time.monotonic()

    def finished(bag: Path, summary: dict[str, Any]) -> None:
        records[bag] = {**record_of(summary), "skipped": False}
        write_index(out, list(records.values()), header)
        display.finished(records[bag])
        if on_record is not None:
            on_record(records[bag])

    def tick(running: list[Job]) -> None:
        display.tick(sum(read_progress(folder) for _, folder in running))

    if jobs:
        runner = _run_local if engine == "local" else _run_ray
        runner(jobs, settings, workers, address, finished, tick)
    display.close()
    index = {**header, "bags": list(records.values()), "wall_s": time.monotonic() - started}
    return index


def failed_count(index: dict[str, Any]) -> int:
    return sum(r.get("status") == "failed" for r in index["bags"])


# -- local -----------------------------------------------------------------------------------------
def worker_main() -> None:
    """A local worker process (`python -m perception_nodes.batch.engines`): (bag, folder, settings) pickled on
    stdin, each bag's summary pickled on stdout, until stdin closes or its parent dies."""
    import pickle
    import sys

    from perception_nodes.batch.task import watch_parent

    watch_parent(os.getppid())
    requests, replies = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # whatever a core prints must not mix into the replies
    while True:
        try:
            job = pickle.load(requests)
        except EOFError:
            return
        replies.write(pickle.dumps(process_bag(*job)))
        replies.flush()


class _LocalWorker:
    """A worker process of this machine (a fresh interpreter: no forked torch / thread state)."""

    def __init__(self) -> None:
        import subprocess
        import sys

        self.process = subprocess.Popen([sys.executable, "-m", "perception_nodes.batch.engines"],
                                        stdin=subprocess.PIPE, stdout=subprocess.PIPE)
        self.job: tuple[Path, Path, Settings] | None = None

    def give(self, job: tuple[Path, Path, Settings]) -> None:
        import pickle

        self.job = job
        self.process.stdin.write(pickle.dumps(job))
        self.process.stdin.flush()

    def reply(self) -> dict[str, Any] | None:
        """The summary of its bag, or None when the process died on it."""
        import pickle

        try:
            return pickle.load(self.process.stdout)
        except (EOFError, OSError, pickle.UnpicklingError):
            self.process.wait()
            return None

    def stop(self) -> None:
        try:
            self.process.stdin.close()
        except OSError:
            pass
        try:
            self.process.wait(timeout=5.0)
        except Exception:
            self.process.kill()
            self.process.wait()


def _died(job: tuple[Path, Path, Settings], code: int | None) -> dict[str, Any]:
    from perception_nodes.batch.task import SUMMARY_FILE, _write_json

    how = f"killed by signal {-code}" if code is not None and code < 0 else f"exit code {code}"
    bag, folder, settings = job
    summary = {"bag": str(bag), "name": folder.name, "status": "failed", "frames": 0,
               "config_hash": settings.config_hash, "error": f"the worker process died on this bag ({how})"}
    folder.mkdir(parents=True, exist_ok=True)
    _write_json(folder / SUMMARY_FILE, summary)
    return summary


def _run_local(jobs: list[Job], settings: Settings, workers: int, _address: str,
               finished: Callable[[Path, dict[str, Any]], None], tick: Callable[[list[Job]], None]) -> None:
    from multiprocessing.connection import wait

    queue = list(jobs)
    pool = [_LocalWorker() for _ in range(min(workers, len(queue)))]
    try:
        for worker in pool:
            worker.give((*queue.pop(0), settings))
        while any(w.job is not None for w in pool):
            busy = [w for w in pool if w.job is not None]
            ready = wait([w.process.stdout for w in busy], timeout=TICK_S)
            for worker in (w for w in busy if w.process.stdout in ready):
                job, summary = worker.job, worker.reply()
                worker.job = None
                if summary is None:  # a crash fails this bag alone: a fresh worker for the bags left
                    summary = _died(job, worker.process.returncode)
                    pool[pool.index(worker)] = worker = _LocalWorker()
                finished(job[0], summary)
                if queue:
                    worker.give((*queue.pop(0), settings))
            tick([(w.job[0], w.job[1]) for w in pool if w.job is not None])
    finally:
        for worker in pool:
            worker.stop()


# -- ray --------------------------------------------------------------------------------------------
def _import_ray() -> Any:
    try:
        import ray
    except ImportError:
        raise SystemExit(f"perception batch: {RAY_INSTALL}") from None
    return ray


def start_ray(address: str, workers: int) -> bool:
    """Connect to the cluster at `address`, or start a small local Ray of `workers` CPUs; True when we started
    (or connected) it and must shut it down."""
    ray = _import_ray()
    if ray.is_initialized():
        return False
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    if address:
        ray.init(address=address, log_to_driver=False)
    else:
        ray.init(num_cpus=workers, object_store_memory=RAY_OBJECT_STORE_BYTES, include_dashboard=False,
                 log_to_driver=False)
    return True


def _ray_task(bag: Path, folder: Path, settings: Settings) -> dict[str, Any]:
    return process_bag(bag, folder, settings)


def _run_ray(jobs: list[Job], settings: Settings, workers: int, address: str,
             finished: Callable[[Path, dict[str, Any]], None], tick: Callable[[list[Job]], None]) -> None:
    ray = _import_ray()
    started = start_ray(address, workers)
    try:
        limit = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        task = ray.remote(num_cpus=1, max_retries=0)(_ray_task)
        queue, running = list(jobs), {}
        while queue or running:
            while queue and len(running) < limit:
                bag, folder = queue.pop(0)
                running[task.remote(bag, folder, settings)] = (bag, folder)
            ready, _ = ray.wait(list(running), num_returns=1, timeout=TICK_S)
            for ref in ready:
                bag, folder = running.pop(ref)
                try:
                    summary = ray.get(ref)
                except Exception as error:  # the worker died (WorkerCrashedError), a node was lost, ...
                    summary = {"bag": str(bag), "name": folder.name, "status": "failed", "frames": 0,
                               "config_hash": settings.config_hash,
                               "error": f"the Ray task failed ({type(error).__name__}: {str(error)[:300]})"}
                finished(bag, summary)
            tick(list(running.values()))
    finally:
        if started:
            ray.shutdown()


if __name__ == "__main__":
    worker_main()

"""Parallel units: a step's command line run as W shards at once, in local worker processes
(`--workers W`) or as Ray tasks (`--executor ray`).

Each worker is the same `sgpose` command with `--shard K/N` appended, so it runs exactly the
unit code, locks and done-markers that a job array's shard runs: the shards' outputs are
what one process writes (`StepEngine`), and a worker that fails or is killed leaves its units
to resume. Inner shards compose with an outer `--shard k/n`: worker j of W takes
shard k + n*j of n*W, the units i with i mod n == k and i // n mod W == j.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
from dataclasses import dataclass
from typing import Callable

from sgpose_cli.errors import SgposeError, UsageError

EXECUTORS = ("local", "ray")
# options of the parent that a worker must not see again (its own --shard is appended)
_STRIP = ("--workers", "--executor", "--shard")


def worker_argv(argv: list[str], shard: tuple[int, int]) -> list[str]:
    """argv without --workers / --executor / --shard (either spelling), plus --shard K/N."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
            continue
        if a in _STRIP:
            skip = True
            continue
        if any(a.startswith(o + "=") for o in _STRIP):
            continue
        out.append(a)
    return out + ["--shard", f"{shard[0]}/{shard[1]}"]


def inner_shards(outer: tuple[int, int], workers: int) -> list[tuple[int, int]]:
    """The W shards (of n*W) that split the outer shard (k, n)."""
    k, n = outer
    return [(k + n * j, n * workers) for j in range(workers)]


def worker_env(workers: int) -> dict[str, str]:
    """The environment of one of W workers: the cores split between them (numba, OpenMP)."""
    per = str(max(1, (os.cpu_count() or 1) // workers))
    return {**os.environ, "NUMBA_NUM_THREADS": per, "OMP_NUM_THREADS": per,
            "SGPOSE_PROGRESS_EVERY": os.environ.get("SGPOSE_PROGRESS_EVERY", "30")}


def run_worker(argv: list[str], env: dict[str, str], log: Callable[[str], None] | None = None,
               tag: str = "", cwd: str | None = None) -> tuple[int, str]:
    """Run `python -m sgpose_cli ARGV` (in cwd) to the end; (exit code, its last stderr
    line). Its stderr lines go to log (prefixed with tag) as they come; stdout is dropped."""
    cmd = [sys.executable, "-m", "sgpose_cli", *argv]
    proc = subprocess.Popen(cmd, env=env, cwd=cwd, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, errors="replace")
    last = ""
    try:
        for line in proc.stderr:
            line = line.rstrip("\n")
            if line:
                last = line
                if log:
                    log(f"{tag}{line}")
        return proc.wait(), last
    except BaseException:
        proc.terminate()      # Ctrl-C / SIGTERM of the parent: the worker stops with it
        proc.wait()
        raise


@dataclass
class ShardExecutor:
    """Runs W workers of one command line over this process's shard; see the module."""

    argv: list[str]
    """The command line of the step (what follows the program name)."""
    workers: int = 0
    """Worker processes or tasks (0 with ray: one per unit to run)."""
    kind: str = "local"
    """local (processes on this machine) or ray (tasks on `ray.init()`'s cluster)."""
    log: Callable[[str], None] | None = None
    """Where the workers' log lines go."""

    def __post_init__(self) -> None:
        if self.kind not in EXECUTORS:
            raise UsageError(f"--executor {self.kind!r}: expected one of {', '.join(EXECUTORS)}")
        if self.workers < 0:
            raise UsageError(f"--workers {self.workers}: must be >= 0")

    def wants(self, n_todo: int) -> bool:
        """Whether n_todo units are worth handing out (more than one, and workers asked)."""
        return n_todo > 1 and (self.kind == "ray" or self.workers > 1)

    def __call__(self, outer: tuple[int, int], n_todo: int) -> None:
        """Run the workers that split shard outer; SgposeError (with a worker's exit code)
        when one fails."""
        w = self.workers or n_todo
        argvs = [worker_argv(self.argv, s) for s in inner_shards(outer, w)]
        if self.log:
            self.log(f"running {n_todo} units in {w} {self.kind} workers")
        outcomes = _run_ray(argvs) if self.kind == "ray" else _run_local(argvs, w, self.log)
        for (rc, last), a in zip(outcomes, argvs):
            if rc:
                err = SgposeError(f"worker `--shard {a[-1]}` exited {rc}: {last}")
                err.exit_code = rc if rc in (1, 2, 3, 130, 143) else 1
                raise err


def _run_local(argvs: list[list[str]], w: int, log) -> list[tuple[int, str]]:
    """Every worker at once in its own process (one relay thread per worker's stderr)."""
    env = worker_env(w)
    out: list[tuple[int, str]] = [(1, "did not start")] * len(argvs)

    def one(j: int) -> None:
        out[j] = run_worker(argvs[j], env, log, tag=f"[worker {j}] ")

    threads = [threading.Thread(target=one, args=(j,), daemon=True) for j in range(len(argvs))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return out


def _ray_task(argv: list[str], env_over: dict[str, str], cwd: str) -> tuple[int, str]:
    """One worker as a Ray task: the command on the task's node, in the driver's directory
    (a shared filesystem); runtime errors raise, so Ray retries them; bad usage or input
    (exit 2 or 3) would fail again and is returned."""
    rc, last = run_worker(argv, {**os.environ, **env_over}, cwd=cwd)
    if rc not in (0, 2, 3):
        raise RuntimeError(f"exit {rc}: {last}")
    return rc, last


def _run_ray(argvs: list[list[str]]) -> list[tuple[int, str]]:
    """Every worker as a task on the Ray cluster of RAY_ADDRESS (a local one without it),
    retried twice; the tasks share the workspace's filesystem."""
    try:
        import ray
    except ImportError:
        raise UsageError("--executor ray needs Ray: pip install 'sgpose[ray]'") from None
    ray.init(address=os.environ.get("RAY_ADDRESS") or None, ignore_reinit_error=True,
             log_to_driver=False, include_dashboard=False)
    task = ray.remote(max_retries=2, retry_exceptions=True, num_cpus=1)(_ray_task)
    env = {k: os.environ[k] for k in os.environ if k.startswith("SGPOSE_")}
    refs = [task.remote(a, env, os.getcwd()) for a in argvs]
    out = []
    for r in refs:
        try:
            out.append(ray.get(r))
        except ray.exceptions.RayError as e:
            out.append((1, str(e).strip().splitlines()[-1][:300]))
    return out

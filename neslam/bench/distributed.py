"""``neslam bench --workers N`` / ``--scheduler ADDRESS``: the bench's runs as Dask tasks.

Each (dataset, method, seed) run is one task. The serial path (:func:`run_suite`) runs
them in :func:`plan_runs`' order (dataset, seed, method) in this process; here they go to
a Dask ``LocalCluster`` of N one-thread worker processes, or to the workers of an existing
scheduler, and the rows come back through ``as_completed``. The result is the same
``dict(rows, series, meta)`` as the serial path's, rows in the same order, so results.md /
results.json are written the same way.

Kept apart:

* pure logic, no Dask: :func:`plan_runs` (which runs, in serial order, and which earlier
  runs' trajectories each needs), :func:`failed_row` (an exception as the serial path's
  failed row), :func:`assemble` (rows sorted into serial order, time ratios, meta);
* :func:`execute_run`, the task body run in a worker;
* :func:`run_suite_distributed`, the Dask plumbing. ``distributed`` is imported only there,
  so ``neslam`` works without Dask installed.

A run that raises, in the worker or in Dask itself (a worker that died), becomes a row with
``status = "failed: Type: message"`` and a ``traceback``, never a crash of the whole bench.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from neslam.bench.config import BenchConfig, DatasetSpec, MethodSpec, resolve_path
from neslam.errors import ConfigError


@dataclass(frozen=True)
class Run:
    """One task: ``method`` on ``dataset`` with ``seed``.

    ``order`` is the run's place in the serial path's loop (dataset index, seed index,
    method index) and sorts the rows; ``deps`` are the names of earlier methods on the same
    dataset and seed whose trajectory this run fuses (``tsdf`` with ``poses: NAME``).
    """

    order: tuple[int, int, int]
    dataset: DatasetSpec
    folder: str | None  # None: a synthetic scene, generated into the cache
    method: MethodSpec
    seed: int
    deps: tuple[str, ...] = ()

    @property
    def key(self) -> tuple[str, str, int]:
        return (self.dataset.name, self.method.name, self.seed)


def bench_seeds(cfg: BenchConfig) -> list[int]:
    """The seeds each (dataset, method) pair runs with: ``cfg.seeds``, else ``[cfg.seed]``."""
    return list(cfg.seeds) if cfg.seeds else [cfg.seed]


def several_seeds(cfg: BenchConfig) -> bool:
    """Whether runs need their seed in folders and names (one seed keeps today's layout)."""
    return len(bench_seeds(cfg)) > 1


def run_dir(out_dir: str | Path, run: Run, several: bool) -> Path:
    """A run's output folder: ``runs/<dataset>/<method>``, ``.../seed<k>`` with several seeds."""
    folder = Path(out_dir) / "runs" / run.dataset.name / run.method.name
    return folder / f"seed{run.seed}" if several else folder


def run_label(run: Run, several: bool) -> str:
    """``dataset/method``, with `` (seed k)`` when several: a run's series key."""
    label = f"{run.dataset.name}/{run.method.name}"
    return f"{label} (seed {run.seed})" if several else label


def progress_line(run: Run, status: str, several: bool) -> str:
    """The one line printed as a run finishes (both paths print the same)."""
    name = f"{run.method.name} [seed {run.seed}]" if several else run.method.name
    return f"[bench] {run.dataset.name:>20s} {name:<18s} {status}"


def plan_runs(cfg: BenchConfig, located, only_datasets=None,
              only_methods=None) -> tuple[list[Run], list[tuple[tuple, dict]]]:
    """The runs of a bench in the serial path's order, and the rows of skipped datasets.

    ``located`` is :func:`neslam.bench.suite.locate_datasets`'s answer. The filters are the
    serial path's: ``only_datasets`` / ``only_methods`` by name, and a method's own
    ``datasets`` list. Skipped rows come as ``(order, row)`` so that :func:`assemble` puts
    them where the serial path does.
    """
    runs: list[Run] = []
    skipped: list[tuple[tuple, dict]] = []
    for di, (spec, folder, skip) in enumerate(located):
        if only_datasets and spec.name not in only_datasets:
            continue
        if skip:
            skipped.append(((di, -1, -1), {"dataset": spec.name, "method": "*",
                                           "status": f"skipped: {skip}", "notes": []}))
            continue
        for si, seed in enumerate(bench_seeds(cfg)):
            earlier: set[str] = set()
            for mi, m in enumerate(cfg.methods):
                if only_methods and m.name not in only_methods:
                    continue
                if m.datasets is not None and spec.name not in m.datasets:
                    continue
                # the serial path hands a run the tracks of the rows before it only
                deps = (m.poses,) if m.type == "tsdf" and m.poses in earlier else ()
                runs.append(Run(order=(di, si, mi), dataset=spec,
                                folder=None if folder is None else str(folder), method=m,
                                seed=seed, deps=deps))
                earlier.add(m.name)
    return runs, skipped


def failed_row(run: Run, exc: BaseException, tb=None) -> dict:
    """The row of a run that raised: the serial path's failed row (status, traceback).

    ``tb`` defaults to the exception's own traceback (for a Dask future's exception, the
    remote one that ``distributed`` attaches).
    """
    tb = exc.__traceback__ if tb is None else tb
    return {"dataset": run.dataset.name, "method": run.method.name, "type": run.method.type,
            "status": f"failed: {type(exc).__name__}: {exc}", "notes": [],
            "traceback": "".join(traceback.format_exception(type(exc), exc, tb, limit=4))}


def payload(row: dict, series: dict | None = None, track=None) -> dict:
    """What a task returns: its row, its ATE series (may be empty) and its trajectory
    (``None`` unless a later run may fuse it)."""
    return {"row": row, "series": series or {}, "track": track}


def assemble(cfg: BenchConfig, runs: list[Run], skipped: list[tuple[tuple, dict]],
             payloads: dict, t_start: float, extra_meta: dict | None = None) -> dict:
    """The suite's ``dict(rows, series, meta)`` from the runs' payloads, in serial order.

    ``payloads`` maps a run's key to its :func:`payload`; a run without one (should not
    happen) gets a failed row. Each row gets its run's ``seed``; time ratios are taken per
    (dataset, seed), against that seed's reference row.
    """
    from neslam.bench.suite import add_time_ratios

    done = []
    for run in runs:
        p = payloads.get(run.key)
        if p is None:
            p = payload(failed_row(run, RuntimeError("the run returned no result")))
        row = dict(p["row"])
        row["dataset"] = run.dataset.name
        row["seed"] = run.seed
        done.append((run.order, run, row, p["series"]))
    groups: dict = {}
    for order, _, row, _ in done:
        groups.setdefault(order[:2], []).append((order, row))  # (dataset, seed) indices
    for members in groups.values():
        add_time_ratios([r for _, r in sorted(members, key=lambda x: x[0])], cfg.reference)
    ordered = sorted([(o, row, s, run) for o, run, row, s in done] +
                     [(o, row, {}, None) for o, row in skipped], key=lambda x: x[0])
    rows = [row for _, row, _, _ in ordered]
    several = several_seeds(cfg)
    series = {run_label(run, several): s for _, _, s, run in ordered if run is not None and s}
    meta = {"reference": cfg.reference, "repeats": cfg.repeats, "seed": bench_seeds(cfg)[0],
            "rpe_delta": cfg.rpe_delta, "started": time.strftime("%Y-%m-%d %H:%M:%S",
                                                                  time.gmtime(t_start)),
            "wall_s": time.time() - t_start, "cpu_count": os.cpu_count()}
    if several:
        meta["seeds"] = bench_seeds(cfg)
    meta.update(extra_meta or {})
    return {"rows": rows, "series": series, "meta": meta}


# --- the task -------------------------------------------------------------------------------
@contextlib.contextmanager
def _file_lock(path: Path):
    """An exclusive lock on ``path`` (POSIX): one worker generates a synthetic scene while
    the others wait for it, instead of all writing the same folder."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock
        yield
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def execute_run(run: Run, cfg: BenchConfig, cache: str, out_dir: str, *deps: dict) -> dict:
    """Dask task body: open the dataset, run one row, return its :func:`payload`.

    ``deps`` are the payloads of the runs named in ``run.deps``. torch is pinned to one
    intra-op thread, since the workers share the machine's cores. Exceptions of the run
    (opening its dataset included) come back as a failed row, not as a task error, so a run
    that fuses this one's trajectory still runs (and says "not available").
    """
    import torch

    from neslam.bench.suite import open_spec, run_row

    torch.set_num_threads(1)
    tracks = {p["row"]["method"]: p["track"] for p in deps
              if p is not None and p.get("track") is not None}
    cache_dir = Path(cache)
    try:
        if run.folder is None:
            with _file_lock(cache_dir / f".{run.dataset.name}.lock"):
                dataset, folder = open_spec(run.dataset, None, cache_dir)
        else:
            dataset, folder = open_spec(run.dataset, Path(run.folder), cache_dir)
        row_dir = run_dir(out_dir, run, several_seeds(cfg))
        row, series = run_row(run.method, dataset, folder, dataclasses.replace(cfg, seed=run.seed),
                              row_dir, tracks, progress=False)
    except Exception as e:
        return payload(failed_row(run, e))
    row["dataset"] = run.dataset.name
    return payload(row, series, tracks.get(run.method.name))


# --- Dask plumbing --------------------------------------------------------------------------
def import_distributed(flag: str = "--workers"):
    """``distributed``, or a one-line error naming the missing package."""
    try:
        import distributed
    except ImportError:
        raise ConfigError(flag, "needs the 'distributed' package (Dask), which is not "
                                "installed: pip install 'dask[distributed]'") from None
    return distributed


@contextlib.contextmanager
def dask_client(workers: int, scheduler: str | None):
    """A client of ``scheduler``, or of a LocalCluster of ``workers`` one-thread processes."""
    distributed = import_distributed("--scheduler" if scheduler else "--workers")
    with contextlib.ExitStack() as stack:
        if scheduler:
            client = stack.enter_context(distributed.Client(scheduler))
        else:
            # memory_limit=0: no per-worker cap (the serial path has none); the nanny would
            # otherwise kill a big run at 95 % of total memory / N
            cluster = stack.enter_context(distributed.LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True,
                dashboard_address=None, memory_limit=0))
            client = stack.enter_context(distributed.Client(cluster))
        yield client


def run_suite_distributed(cfg: BenchConfig, out_dir: str | Path, workers: int = 1,
                          scheduler: str | None = None, progress: bool = True,
                          only_datasets=None, only_methods=None) -> dict:
    """:func:`neslam.bench.suite.run_suite` with each run a Dask task; same result dict.

    With ``scheduler`` the runs go to that cluster's workers (which need neslam installed
    and the datasets, cache and ``out_dir`` at the same paths); otherwise to a LocalCluster
    of ``workers`` processes. Config and dataset-folder errors raise here, before any task.
    """
    from neslam.bench.suite import check_methods, locate_datasets

    distributed = import_distributed("--scheduler" if scheduler else "--workers")
    out_dir = Path(out_dir).resolve()
    check_methods(cfg)  # a bad option or folder raises here, before anything is written
    located = locate_datasets(cfg)
    cache = resolve_path(cfg.cache) if not Path(cfg.cache).is_absolute() else Path(cfg.cache)
    cache = cache.resolve()
    runs, skipped = plan_runs(cfg, located, only_datasets, only_methods)
    several = several_seeds(cfg)
    t_start = time.time()
    payloads: dict = {}
    with dask_client(workers, scheduler) as client:
        n_workers = len(client.scheduler_info().get("workers", {}))
        futures: dict = {}  # run key -> future
        run_of: dict = {}  # future key -> run
        for run in runs:  # serial order: a run's deps were submitted before it
            deps = [futures[(run.dataset.name, d, run.seed)] for d in run.deps]
            fut = client.submit(execute_run, run, cfg, str(cache), str(out_dir), *deps,
                                pure=False)
            futures[run.key] = fut
            run_of[fut.key] = run
        for fut in distributed.as_completed(list(futures.values())):
            run = run_of[fut.key]
            try:
                p = fut.result()
            except Exception as e:  # the task itself died (worker killed, unpicklable, ...)
                p = payload(failed_row(run, e))
            payloads[run.key] = p
            if progress:
                print(progress_line(run, p["row"]["status"], several), flush=True)
    extra = {"workers": n_workers}
    if scheduler:
        extra["scheduler"] = scheduler
    return assemble(cfg, runs, skipped, payloads, t_start, extra)

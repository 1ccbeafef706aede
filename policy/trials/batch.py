"""Analyse every trial of a dataset into one table of statistics with labels.

:func:`run_batch` finds the trials (:func:`palpate.policy.trials.dataset.discover_trials`),
analyses each with :func:`palpate.perception.pipeline.analyze_video` and
writes one CSV row per trial: the labels (:data:`LABEL_COLUMNS`), then the
flattened analysis summary (:func:`palpate.perception.features.flatten_summary`;
a summary key equal to a label column, such as ``period_frames``, becomes
``analysis.period_frames``).

Resumable: every trial's result is a small JSON file in the *parts* folder
(``<table>.parts/`` by default) written atomically as soon as the trial is
done.  A trial whose part exists and whose inputs (labels, video size and
time, analysis settings, palpate version) are unchanged is skipped unless
``force``; the table is rebuilt from the parts at the end, so an interrupted
or failed batch loses nothing already computed.  A trial the analysis
rejects (not periodic, too short, ...) is kept in the table with its error
message and no statistics.

Where the work runs: worker processes on this machine by default
(:class:`concurrent.futures.ProcessPoolExecutor`), or a Dask distributed
cluster given by its scheduler address (the workers must see the dataset
at the same path).  Results are written by this process in either case, so
the table does not depend on where the trials ran.  A local worker (or
this process, analysing the trials one after another) keeps the memory an
analysis frees for the next trial instead of faulting it in again
(:mod:`palpate.heap`; from its second trial on, most of a
640x480x243 video's 0.6-2.6 s of system time are gone).

Stopping: ``run_batch(..., stop=...)`` asks ``stop()`` between trials.
Once it is true no trial is started any more; the trials in progress
finish (local workers; on a Dask cluster the unfinished ones are
cancelled), their parts are written, the table is written with the
trials done, and :class:`BatchInterrupted` (an operator stop, exit code
130) tells how far it got.  An exception in this process while waiting
(``KeyboardInterrupt`` at a second Ctrl+C) terminates the local workers
before it propagates, so no worker outlives the batch.  Workers ignore
SIGINT: a Ctrl+C reaches the whole process group, and only this process
decides what it means.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import csv
import hashlib
import io
import json
import logging
import multiprocessing
import os
import signal
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

from palpate.errors import OperatorStopError, UserError
from palpate.drivers import require_extra
from palpate.atomic import atomic_write_text
from palpate.jsonable import to_plain
from palpate.threads import set_thread_budget, thread_budget
from palpate.policy.trials.dataset import LABELS_FILE, Trial, discover_trials
from palpate.heap import WORKER_HEAP_VARIABLES, kept_heap, user_tuned_malloc

__all__ = [
    "LABEL_COLUMNS",
    "BatchSummary",
    "BatchInterrupted",
    "SchedulerUnreachable",
    "TrialJob",
    "analyze_trial",
    "run_batch",
    "read_table",
    "default_parts_dir",
]

log = logging.getLogger(__name__)

#: columns every table starts with (the labels of a trial)
LABEL_COLUMNS = (
    "trial_id",
    "object",
    "trial",
    "take",
    "fill_index",
    "fill_ml",
    "period_frames",
    "fps",
    "source",
    "amplitude_mm",
    "pose_x_px",
    "pose_y_px",
    "pose_tilt_deg",
    "pose_scale",
    "lighting_level",
    "lighting_gradient",
    "lighting_gradient_deg",
    "lighting_flicker",
    "error",
)
#: label columns a table must have for training
REQUIRED_COLUMNS = ("trial_id", "object", "trial", "fill_index", "error")
_PART_VERSION = 1


class SchedulerUnreachable(ConnectionError):
    """The Dask scheduler could not be reached (exit code 2 on the command line)."""


@dataclass(frozen=True)
class TrialJob:
    """What a worker needs to analyse one trial (picklable)."""

    trial_id: str
    video: str
    period_frames: float | None
    settings: object
    center_xy: tuple[float, float] | None = None
    axis_xy: tuple[float, float] | None = None
    roi: tuple[int, int, int, int] | None = None
    fps: float | None = None  #: the labels' frame rate, Hz (used when the container gives none it believes)
    strict: bool = False  #: a video shorter than its container lists is rejected, not a warning


@dataclass(frozen=True)
class BatchSummary:
    """Outcome of a batch.

    Attributes
    ----------
    table : Path
    total, computed, skipped, failed : int
        Trials in the dataset; analysed now; reused from parts; rejected
        by the analysis (kept with their error).
    """

    table: Path
    total: int
    computed: int
    skipped: int
    failed: int


class BatchInterrupted(OperatorStopError):
    """The operator stopped the batch after the trials in progress; the table holds the trials done.

    Attributes
    ----------
    summary : BatchSummary
        What is in the table (``computed`` counts the trials analysed before the stop).
    pending : int
        Trials not analysed (rerun the batch to do them; the parts are kept).
    """

    def __init__(self, summary: BatchSummary, pending: int) -> None:
        super().__init__(f"operator stop: {summary.total - pending} of {summary.total} trials in {summary.table}, "
                         f"{pending} not analysed (run the batch again to finish them)")
        self.summary = summary
        self.pending = pending


def analyze_trial(job: TrialJob) -> dict:
    """Analyse one trial; runs in a worker.

    Returns
    -------
    dict
        ``{"summary": dict | None, "error": str | None}``: the analysis
        summary, or the message of the input error that stopped it.
    """
    from palpate.perception.pipeline import analyze_video
    from palpate.policy.trials.dataset import read_probe_window
    from palpate.sensing.errors import SourceError
    from palpate.sensing.video_file import read_video

    try:
        gain = None
        period = job.period_frames
        if Path(job.video).is_dir():  # a probe run: its last accepted window, at that window's gain
            window = read_probe_window(job.video)
            video, gain = window.frames, window.gain
            period = period if period is not None else window.period_frames
        else:
            video, _ = read_video(job.video, fps=job.fps, strict=job.strict)
        result = analyze_video(video, period, job.settings, gain=gain, center_xy=job.center_xy,
                               axis_xy=job.axis_xy, roi=job.roi)
    except (ValueError, SourceError) as exc:
        return {"summary": None, "error": f"{exc.__class__.__name__}: {exc}"}
    return {"summary": result.summary(), "error": None}


# --------------------------------------------------------------------------- parts


def default_parts_dir(table: Path) -> Path:
    """``table.csv`` -> ``table.parts/`` next to it."""
    return table.with_name(table.stem + ".parts")


def _part_path(parts: Path, trial_id: str) -> Path:
    return parts / (trial_id.replace("/", "__") + ".json")


def _fingerprint(trial: Trial, settings_plain: object, version: str) -> str:
    stat = trial.video.stat()
    digest = hashlib.sha256()
    digest.update((trial.labels_path or trial.folder / LABELS_FILE).read_bytes())
    digest.update(json.dumps([str(trial.video.name), stat.st_size, stat.st_mtime_ns, settings_plain, version],
                             sort_keys=True, default=str).encode())
    return digest.hexdigest()


def _read_part(path: Path, fingerprint: str) -> dict | None:
    try:
        part = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return None
    except (OSError, json.JSONDecodeError) as exc:
        log.warning("%s: unreadable result, recomputing (%s)", path, exc)
        return None
    if part.get("version") != _PART_VERSION or part.get("fingerprint") != fingerprint:
        log.info("%s: inputs or settings changed, recomputing", path.name)
        return None
    return part


def _label_row(trial: Trial) -> dict:
    lab = trial.labels
    row = {
        "trial_id": trial.trial_id,
        "object": lab.object,
        "trial": lab.trial,
        "take": lab.take,
        "fill_index": lab.fill_index,
        "fill_ml": lab.fill_ml,
        "period_frames": lab.period_frames,
        "fps": lab.fps,
        "source": lab.source,
        "amplitude_mm": lab.amplitude_mm,
    }
    row.update({f"pose_{k}": v for k, v in to_plain(lab.pose).items()})
    row.update({f"lighting_{k}": v for k, v in to_plain(lab.lighting).items()})
    return row


# --------------------------------------------------------------------------- execution


def _job(trial: Trial, settings: object, auto_geometry: bool, strict: bool = False) -> TrialJob:
    geometry = trial.labels.geometry
    common = dict(fps=trial.labels.fps, strict=strict)
    if auto_geometry:
        return TrialJob(trial.trial_id, str(trial.video), trial.labels.period_frames, settings, **common)
    return TrialJob(trial.trial_id, str(trial.video), trial.labels.period_frames, settings,
                    center_xy=geometry.center_xy, axis_xy=geometry.axis_xy, roi=geometry.roi_xywh, **common)


def _never() -> bool:
    return False


def _start_worker(threads: int) -> None:
    """Initializer of a local worker: Ctrl+C is for the parent to interpret, never for a worker; its threads.

    Each worker gets its share of the cores (``threads``) for palpate's own
    thread pools, SciPy's FFTs and OpenCV, so the workers do not take turns
    on oversubscribed cores.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import cv2

    set_thread_budget(threads)
    cv2.setNumThreads(threads)


#: the BLAS libraries' thread counts, read once when a worker imports numpy: set for the workers (unless the
#: user set them) to the worker's share of the cores, like palpate's own budget
BLAS_THREAD_VARIABLES = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def _workers_environment(threads: int) -> Iterator[None]:
    """The variables the spawned workers inherit, for as long as the pool lives; then as they were.

    The BLAS thread variables (:data:`BLAS_THREAD_VARIABLES`, each unless the
    user set it) and, unless the user tunes malloc, glibc's malloc settings
    that keep a worker's freed memory for its next trial
    (:data:`palpate.heap.WORKER_HEAP_VARIABLES`).
    """
    wanted = {name: str(threads) for name in BLAS_THREAD_VARIABLES}
    if not user_tuned_malloc():
        wanted.update(WORKER_HEAP_VARIABLES)
    added = [name for name in wanted if name not in os.environ]
    for name in added:
        os.environ[name] = wanted[name]
    try:
        yield
    finally:
        for name in added:
            os.environ.pop(name, None)


def _terminate_workers(pool: concurrent.futures.ProcessPoolExecutor) -> None:
    """End every worker process of ``pool`` now (running trials are lost; parts written are kept)."""
    terminate = getattr(pool, "terminate_workers", None)  # Python >= 3.14
    if terminate is not None:
        terminate()
    else:
        processes = list((getattr(pool, "_processes", None) or {}).values())
        for process in processes:
            if process.is_alive():
                process.terminate()
        for process in processes:
            process.join(timeout=5.0)
            if process.is_alive():
                process.kill()
                process.join(timeout=5.0)
    pool.shutdown(wait=False, cancel_futures=True)


def _submit_without_sigint(pool: concurrent.futures.ProcessPoolExecutor, job: TrialJob) -> concurrent.futures.Future:
    """``pool.submit`` with SIGINT blocked in this thread, so a worker it spawns starts with SIGINT blocked.

    The mask is inherited across fork and exec: a Ctrl+C while a worker
    imports (before its initializer runs) cannot print a traceback there.
    A SIGINT arriving meanwhile waits and is delivered here when unblocked.
    """
    block = getattr(signal, "pthread_sigmask", None)
    if block is None:  # pragma: no cover - Windows: no signal masks
        return pool.submit(analyze_trial, job)
    previous = block(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        return pool.submit(analyze_trial, job)
    finally:
        block(signal.SIG_SETMASK, previous)


def _run_local(
    jobs: Sequence[TrialJob], workers: int, stop: Callable[[], bool], stop_now: Callable[[], bool]
) -> Iterator[tuple[TrialJob, dict]]:
    """Results as trials finish; no trial starts once ``stop()`` is true (those in progress finish).

    Once ``stop_now()`` is true the workers are terminated and KeyboardInterrupt is raised
    (within 0.2 s; in one process, after the trial in progress).
    """
    if workers <= 1 or len(jobs) <= 1:
        with kept_heap() if len(jobs) > 1 else contextlib.nullcontext():  # one video after another, as a worker
            for job in jobs:
                if stop_now():
                    raise KeyboardInterrupt
                if stop():
                    return
                yield job, analyze_trial(job)
        return
    context = multiprocessing.get_context("spawn")
    threads = max(1, thread_budget() // workers)
    with _workers_environment(threads):
        yield from _run_pool(jobs, workers, threads, context, stop, stop_now)


def _run_pool(
    jobs: Sequence[TrialJob], workers: int, threads: int, context: multiprocessing.context.BaseContext,
    stop: Callable[[], bool], stop_now: Callable[[], bool],
) -> Iterator[tuple[TrialJob, dict]]:
    """:func:`_run_local`'s pool of ``workers`` processes of ``threads`` threads each."""
    pool = concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=context,
                                                  initializer=_start_worker, initargs=(threads,))
    waiting = list(reversed(jobs))
    running: dict[concurrent.futures.Future, TrialJob] = {}
    try:
        while waiting or running:
            while waiting and len(running) < workers and not stop():  # one trial per worker: none queued ahead
                job = waiting.pop()
                running[_submit_without_sigint(pool, job)] = job
            if not running:
                break
            done, _ = concurrent.futures.wait(running, timeout=0.2, return_when=concurrent.futures.FIRST_COMPLETED)
            if stop_now():
                raise KeyboardInterrupt  # from here, not from the signal handler: no lock of the pool is held
            for future in done:
                yield running.pop(future), future.result()
    except BaseException:  # KeyboardInterrupt (stop now), a broken worker, the caller closing the generator
        _terminate_workers(pool)
        raise
    pool.shutdown(wait=True)


def _run_dask(
    jobs: Sequence[TrialJob], scheduler: str, timeout_s: float, stop: Callable[[], bool]
) -> Iterator[tuple[TrialJob, dict]]:
    distributed = require_extra("distributed", "dask", "batch --scheduler")
    Client, as_completed = distributed.Client, distributed.as_completed

    try:
        client = Client(scheduler, timeout=timeout_s, set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise SchedulerUnreachable(f"cannot reach the Dask scheduler at {scheduler} ({exc})") from None
    try:
        futures = {client.submit(analyze_trial, job, key=f"palpate-trial-{i}-{job.trial_id}", pure=False): job
                   for i, job in enumerate(jobs)}
        for future in as_completed(list(futures), loop=client.loop):
            if stop():
                client.cancel([f for f in futures if not f.done()])
                return
            yield futures[future], future.result()
    finally:
        client.close()


def run_batch(
    root: str | os.PathLike,
    table: str | os.PathLike | None = None,
    *,
    settings: object = None,
    auto_geometry: bool = False,
    force: bool = False,
    workers: int | None = None,
    scheduler: str | None = None,
    connect_timeout_s: float = 10.0,
    parts_dir: str | os.PathLike | None = None,
    progress: Callable[[int, int, str, str], None] | None = None,
    strict: bool = False,
    stop: Callable[[], bool] | None = None,
    stop_now: Callable[[], bool] | None = None,
) -> BatchSummary:
    """Analyse every trial under ``root`` and write the table.

    Parameters
    ----------
    root : path-like
        Dataset folder (see :mod:`palpate.policy.trials.dataset`).
    table : path-like, optional
        CSV to write; default ``root/table.csv``.
    settings : AnalysisSettings, optional
        Analysis settings; default: the shared preset :data:`palpate.perception.pipeline.DEFAULT_ANALYSIS`.
    auto_geometry : bool
        Ignore the labels' annotated p, a and ROI and let the analysis
        estimate them.
    force : bool
        Recompute trials whose results exist.
    workers : int, optional
        Local worker processes (default: CPU count); 1 runs in this process.
    scheduler : str, optional
        ``tcp://host:port`` of a Dask scheduler; overrides ``workers``.
    connect_timeout_s : float
        How long to try reaching the scheduler.
    parts_dir : path-like, optional
        Per-trial results; default ``<table>.parts`` next to the table.
    progress : callable, optional
        ``progress(done, total, trial_id, status)`` with status
        ``"skipped"``, ``"done"`` or ``"failed"``, in this process.
    strict : bool
        Reject a trial whose video yields fewer frames than its container
        lists (otherwise a logged warning).
    stop : callable, optional
        Asked between trials; once true, no trial starts, those in progress
        finish and :class:`BatchInterrupted` is raised after the table of
        the trials done is written.
    stop_now : callable, optional
        Polled while waiting (every 0.2 s) and between trials; once true,
        the workers are terminated and KeyboardInterrupt is raised (what
        was written stays).

    Raises
    ------
    ValueError
        Bad dataset (see :func:`discover_trials`).
    SchedulerUnreachable
        No scheduler at ``scheduler``; nothing is computed, nothing removed.
    BatchInterrupted
        ``stop()`` became true before every trial was analysed.
    """
    from palpate.perception.classification import palpate_version
    from palpate.perception.pipeline import DEFAULT_ANALYSIS

    if scheduler is not None and not scheduler.startswith(("tcp://", "tls://")):
        raise UserError(f"--scheduler {scheduler!r}: expected an address like tcp://host:8786")
    root = Path(root)
    trials = discover_trials(root)
    table = Path(table) if table is not None else root / "table.csv"
    parts = Path(parts_dir) if parts_dir is not None else default_parts_dir(table)
    settings = settings if settings is not None else DEFAULT_ANALYSIS
    settings_plain = to_plain(settings)
    version = palpate_version()
    total = len(trials)
    results: dict[str, dict] = {}
    jobs: list[TrialJob] = []
    fingerprints: dict[str, str] = {}
    done = 0
    for trial in trials:
        fingerprints[trial.trial_id] = _fingerprint(trial, [settings_plain, auto_geometry], version)
        part = None if force else _read_part(_part_path(parts, trial.trial_id), fingerprints[trial.trial_id])
        if part is not None:
            results[trial.trial_id] = part
            done += 1
            if progress:
                progress(done, total, trial.trial_id, "skipped")
        else:
            jobs.append(_job(trial, settings, auto_geometry, strict))
    skipped = done
    stop = stop if stop is not None else _never
    stop_now = stop_now if stop_now is not None else _never
    runner = (_run_dask(jobs, scheduler, connect_timeout_s, stop) if scheduler
              else _run_local(jobs, workers if workers is not None else thread_budget(), stop, stop_now))
    if jobs:
        try:
            for job, outcome in runner:
                part = {"version": _PART_VERSION, "trial_id": job.trial_id,
                        "fingerprint": fingerprints[job.trial_id], **outcome}
                text = json.dumps(part)
                atomic_write_text(_part_path(parts, job.trial_id), text)
                results[job.trial_id] = json.loads(text)  # exactly what a later run reads back
                done += 1
                if progress:
                    progress(done, total, job.trial_id, "failed" if outcome["error"] else "done")
        finally:
            runner.close()  # an exception here (Ctrl+C twice) ends the workers now, not at garbage collection
    failed = sum(1 for part in results.values() if part.get("error"))
    _write_table(table, [t for t in trials if t.trial_id in results], results)
    summary = BatchSummary(table=table, total=total, computed=done - skipped, skipped=skipped, failed=failed)
    if len(results) < total:
        raise BatchInterrupted(summary, pending=total - len(results))
    return summary


# --------------------------------------------------------------------------- table


def _cell(value: object) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)  # shortest text that reads back to the same float
    return str(value)


def _write_table(table: Path, trials: Sequence[Trial], results: dict[str, dict]) -> None:
    from palpate.perception.features import flatten_summary

    rows = []
    stat_columns: list[str] = []  # in order of first appearance
    for trial in trials:
        part = results[trial.trial_id]
        row = _label_row(trial)
        row["error"] = part.get("error")
        if part.get("summary") is not None:
            stats = {(f"analysis.{k}" if k in LABEL_COLUMNS else k): v for k, v in flatten_summary(part["summary"]).items()}
            for key in stats:
                if key not in stat_columns:
                    stat_columns.append(key)
            row.update(stats)
        rows.append(row)
    columns = list(LABEL_COLUMNS) + [c for c in stat_columns if c not in LABEL_COLUMNS]
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(columns)
    for row in rows:
        writer.writerow([_cell(row.get(c)) for c in columns])
    atomic_write_text(table, buffer.getvalue(), newline="")


def read_table(path: str | os.PathLike, required: Sequence[str] = REQUIRED_COLUMNS) -> list[dict[str, str]]:
    """Rows of a batch table as dicts of strings.

    Raises
    ------
    ValueError
        Unreadable file, no rows, or missing required columns (named).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise UserError(f"{path}: cannot read table ({exc.strerror or exc})") from None
    reader = csv.DictReader(io.StringIO(text))
    columns = reader.fieldnames or []
    missing = [c for c in required if c not in columns]
    if missing:
        raise UserError(f"{path}: missing columns {', '.join(missing)}")
    rows = list(reader)
    if not rows:
        raise UserError(f"{path}: the table has no rows")
    return rows

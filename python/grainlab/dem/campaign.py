"""Oedometer campaigns: initial states x samples x loading programs on ``dask.distributed``.

Each preparation and each loading program is one task on a :class:`distributed.Client`: a
``LocalCluster`` of this machine by default (one single-threaded worker per core), or the
scheduler at ``scheduler`` (``tcp://host:8786``) for a cluster whose workers share the campaign
directory.  Layout of the directory::

    campaign.json                      the parameters (a second call must agree)
    index.json                         the finished runs (rebuilt from the files if lost)
    preparations/<state>_n<N>_s<seed>.h5     prepared initial state (a Simulation file)
    preparations/<state>_n<N>_s<seed>.json   its stages, timings and Table 4.1 measures
    preparations/<state>_n<N>_s<seed>.work/  stage files and checkpoint
    runs/<state>_n<N>_s<seed>_<program>.h5   one oedometer run file (:mod:`.oedometer`)
    runs/<...>.h5.work/                      records and checkpoint while it runs

Running a campaign again skips every finished preparation and run and resumes interrupted ones
from their checkpoints (kill it at any time: a finished run is never redone or lost).  Ctrl-C or
SIGTERM to the process that runs the campaign (``kill``; a batch scheduler's notice before its
time limit) stops it cleanly: the workers are asked to checkpoint their running tasks at the end
of the current chunk, the call waits for them (up to ``stop_timeout`` seconds) and raises.
SIGTERM to a worker process stops its task the same way (:class:`StopOnSigterm`); only a worker
killed outright loses the steps since its last periodic checkpoint.
DLi and DLo of sample s start from the DHi configuration of sample s (sec. 4.3): their tasks
wait for that DHi preparation and reuse its stage files.
"""
from __future__ import annotations

import inspect
import json
import os
import signal
import threading
import time
import uuid
from dataclasses import asdict, dataclass
from pathlib import Path

from distributed import WorkerPlugin

from ..io.dem_state import write_json_atomic
from .oedometer import RUN_FORMAT, program as named_program
from .protocols import STATES, check_state_names
from .simulation import Terminated, clear_stop_request, request_stop, sigterm_handler, sigterm_is_ours

__all__ = ["Campaign", "RunSpec", "CampaignError", "RunInterrupted", "StopOnSigterm"]

_FORMAT = "grainlab.dem.campaign/1"


class CampaignError(ValueError):
    """Inconsistent campaign parameters (e.g. a directory holding another campaign)."""


class RunInterrupted(RuntimeError):
    """A task stopped on request (its checkpoint is written; the next call resumes it).  Raised
    on the worker instead of :class:`~grainlab.dem.simulation.Terminated`: a KeyboardInterrupt
    escaping a dask task shuts its worker down."""


def _stopped_on_request(task):
    """Run ``task()`` as a campaign task: a stop request left by an earlier task of this worker
    process is withdrawn first, and a stop becomes :class:`RunInterrupted`."""
    clear_stop_request()
    try:
        return task()
    except Terminated as err:
        raise RunInterrupted(str(err)) from None


def _request_stop_on_sigterm(signum, frame):
    request_stop()
    signal.signal(signal.SIGTERM, signal.SIG_DFL)       # a second SIGTERM kills


class StopOnSigterm(WorkerPlugin):
    """Worker plugin (``Client.register_plugin``) held while a campaign runs: SIGTERM to a worker
    process checkpoints and stops its task at the end of the current chunk instead of killing it
    mid-chunk.  A batch scheduler signals every process of a job, workers included, and the
    client's own stop request may come too late for a worker killed at once.  Installed only
    where SIGTERM has its default action (the handler of a ``dask worker`` command stays)."""

    name = "grainlab-stop-on-sigterm"

    def setup(self, worker=None):
        if sigterm_is_ours():
            signal.signal(signal.SIGTERM, _request_stop_on_sigterm)

    def teardown(self, worker=None):
        if threading.current_thread() is threading.main_thread() and \
                signal.getsignal(signal.SIGTERM) is _request_stop_on_sigterm:
            signal.signal(signal.SIGTERM, signal.SIG_DFL)


@dataclass(frozen=True)
class RunSpec:
    state: str
    seed: int
    n: int
    program: str

    @property
    def preparation(self) -> str:
        return f"{self.state}_n{self.n}_s{self.seed}"

    @property
    def name(self) -> str:
        return f"{self.preparation}_{self.program.replace(':', '-').replace('.', 'p')}"


def _slug_ok(program: str) -> str:
    named_program(program)            # raises on an unknown program
    return program


# ------------------------------------------------------------------------------ the tasks
def _limit_threads(threads):
    if threads:
        import grainlab
        grainlab.set_num_threads(int(threads))


def prepare_task(directory: str, state: str, n: int, seed: int, options: dict, threads: int | None,
                 basis: str | None = None) -> str:
    """One preparation (runs on a worker).  ``basis``: the finished DHi preparation whose stage
    files a DLi/DLo preparation starts from."""
    _limit_threads(threads)
    return _stopped_on_request(lambda: _prepare(directory, state, n, seed, options, basis))


def _prepare(directory, state, n, seed, options, basis):
    from .measures import internal_state
    from .protocols import prepare, share_dhi_stages
    from .report import three_contact_rattlers

    prep_dir = Path(directory) / "preparations"
    name = f"{state}_n{n}_s{seed}"
    final, info_file, work = prep_dir / f"{name}.h5", prep_dir / f"{name}.json", prep_dir / f"{name}.work"
    if final.exists() and info_file.exists():
        return str(final)
    if basis is not None:
        share_dhi_stages(basis + ".work", work)
    t0 = time.perf_counter()
    prep = prepare(state, n, seed, workdir=work, progress=False, **options)
    sim = prep.simulation
    st = internal_state(sim, min_contacts=4 if sim.friction == 0 else 2)
    measures = {"Phi": st.solid_fraction, "z": st.coordination, "z_star": st.coordination_star,
                "x0": st.rattler_fraction, "K0": st.K0, "K0_normal": st.K0_normal, "c2": st.c2, "f2": st.f2,
                "f2_first_order": st.f2_first_order,
                "K0_estimate": st.K0_estimate, "K0_estimate_first_order": st.K0_estimate_first_order,
                "sigma1": float(st.stress[0, 0]), **three_contact_rattlers(sim)}
    sim.save(final, overwrite=True)
    # the parameters in force, defaults included: a later default change must not relabel a sample
    effective = {k: v.default for k, v in inspect.signature(prepare).parameters.items()
                 if v.kind is inspect.Parameter.KEYWORD_ONLY and k not in ("workdir", "progress", "material")}
    effective.update(options)
    write_json_atomic(info_file, {"state": state, "n": n, "seed": seed, "options": options,
                                  "parameters": {k: v for k, v in effective.items() if isinstance(v, (int, float, str))},
                                  "stages": prep.stages,
                            "steps": prep.steps, "wall_time": prep.wall_time,
                            "wall_time_this_call": time.perf_counter() - t0, "measures": measures})
    return str(final)


def program_task(directory: str, prepared: str, spec: dict, threads: int | None) -> dict:
    """One loading program on a prepared state (runs on a worker)."""
    _limit_threads(threads)
    return _stopped_on_request(lambda: _run_program(directory, prepared, spec))


def _run_program(directory, prepared, spec):
    from .oedometer import run_program

    run = RunSpec(**spec)
    output = Path(directory) / "runs" / f"{run.name}.h5"
    if not output.exists():
        result = run_program(prepared, run.program, output, metadata=spec, progress=False)
        wall, steps = result.wall_time, result.steps
    else:
        wall, steps = None, None
    return {**spec, "name": run.name, "file": str(output.relative_to(directory)), "wall_time": wall, "steps": steps,
            "finished": time.strftime("%Y-%m-%dT%H:%M:%S")}


def _raise_terminated(signum, frame):
    # the campaign's main thread waits on dask: a flag would not wake it, an exception does
    raise Terminated("SIGTERM: the campaign is stopping")


# ------------------------------------------------------------------------------ the campaign
class Campaign:
    """``states`` x ``samples`` (seeds 0..samples-1, or ``seeds``) x ``programs`` with N grains.

    ``preparation``: keyword arguments of :func:`~grainlab.dem.protocols.prepare` (stress,
    inertial_number, ...).  Parameters are stored in ``campaign.json``; reopening a directory
    with different N or preparation options is an error (states, samples and programs may grow).
    """

    def __init__(self, directory, states=STATES, samples: int = 3, n: int = 4000, programs=("cycle",), *,
                 seeds=None, preparation: dict | None = None):
        self.directory = Path(directory)
        self.states = check_state_names(states)
        if seeds is None:
            if int(samples) != samples or samples < 1:
                raise CampaignError(f"samples must be a positive integer, got {samples!r}")
            seeds = range(int(samples))
        self.seeds = [int(s) for s in seeds]
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise CampaignError(f"seeds must be distinct and non-empty, got {self.seeds}")
        if int(n) != n or n < 30:
            raise CampaignError(f"n must be an integer >= 30, got {n!r}")
        self.n = int(n)
        programs = [p.strip() for p in programs.split(",")] if isinstance(programs, str) else list(programs)
        self.programs = [_slug_ok(p) for p in programs]
        self.preparation = dict(preparation or {})
        self._check_directory()

    def _check_directory(self):
        meta = self.directory / "campaign.json"
        if meta.exists():
            old = json.loads(meta.read_text())
            if old.get("format") != _FORMAT:
                raise CampaignError(f"{meta} is not a grainlab campaign")
            if old["n"] != self.n or old["preparation"] != json.loads(json.dumps(self.preparation)):
                raise CampaignError(f"{self.directory} holds a campaign with n = {old['n']} and preparation "
                                    f"{old['preparation']}; use another directory for n = {self.n}, {self.preparation}")

    @classmethod
    def open(cls, directory) -> "Campaign":
        """The campaign stored in ``directory`` (all states, seeds and programs it has run)."""
        directory = Path(directory)
        meta = directory / "campaign.json"
        if not meta.exists():
            raise CampaignError(f"{directory} holds no campaign (no campaign.json)")
        old = json.loads(meta.read_text())
        return cls(directory, old["states"], n=old["n"], programs=old["programs"], seeds=old["seeds"],
                   preparation=old["preparation"])

    # ------------------------------------------------------------------ bookkeeping
    def runs(self) -> list[RunSpec]:
        return [RunSpec(s, seed, self.n, p) for s in self.states for seed in self.seeds for p in self.programs]

    def run_file(self, run: RunSpec) -> Path:
        return self.directory / "runs" / f"{run.name}.h5"

    def preparation_file(self, state: str, seed: int) -> Path:
        return self.directory / "preparations" / f"{state}_n{self.n}_s{seed}.h5"

    def prepared(self, state: str, seed: int) -> bool:
        """Whether that preparation is finished (its state file and its JSON summary exist)."""
        final = self.preparation_file(state, seed)
        return final.exists() and final.with_suffix(".json").exists()

    def status(self) -> dict:
        """name -> "finished" | "interrupted" (a workdir with records or a checkpoint) | "pending"."""
        return {run.name: self.status_of(run) for run in self.runs()}

    def progress(self) -> list[dict]:
        """Where every run stands, from the files alone (safe while the campaign runs): one dict
        per run with its ``status`` (as :meth:`status`), the ``stops`` of its program, the stops
        ``done``, the ``phase`` of the running stop ("path" or "equilibrate") and the step of
        its ``checkpoint`` (None where there is none), and whether its initial state is
        ``prepared``."""
        import h5py

        out = []
        for run in self.runs():
            f = self.run_file(run)
            work = f.with_name(f.name + ".work")
            stops = len(named_program(run.program).segments())
            entry = {"name": run.name, "status": self.status_of(run), "stops": stops,
                     "done": stops if f.exists() else 0, "phase": None, "checkpoint": None,
                     "prepared": self.prepared(run.state, run.seed)}
            if not f.exists() and work.exists():
                records = sorted(work.glob("record_*.h5"))
                entry["done"] = max(0, len(records) - 1)        # record 0 is the initial state
                meta = work / "progress.json"
                if meta.exists():
                    entry["phase"] = json.loads(meta.read_text()).get("phase")
                if (work / "current.h5").exists():
                    try:
                        with h5py.File(work / "current.h5", "r") as h:
                            entry["checkpoint"] = int(h.attrs["steps"])
                    except OSError:            # being replaced right now
                        pass
            out.append(entry)
        return out

    def status_of(self, run: RunSpec) -> str:
        f = self.run_file(run)
        return "finished" if f.exists() else "interrupted" if f.with_name(f.name + ".work").exists() else "pending"

    def index(self) -> list[dict]:
        """The finished runs (from index.json, completed from the run files on disk)."""
        path = self.directory / "index.json"
        entries = json.loads(path.read_text())["runs"] if path.exists() else []
        known = {e["name"] for e in entries}
        import h5py
        for f in sorted((self.directory / "runs").glob("*.h5")):
            if f.stem in known:
                continue
            with h5py.File(f, "r") as h:
                if h.attrs.get("format") != RUN_FORMAT:
                    continue
                meta = json.loads(h.attrs["metadata"])
            entries.append({**meta, "name": f.stem, "file": str(f.relative_to(self.directory)),
                            "wall_time": None, "steps": None, "finished": None})
        return entries

    def _save_meta(self):
        self.directory.mkdir(parents=True, exist_ok=True)
        meta = self.directory / "campaign.json"
        old = json.loads(meta.read_text()) if meta.exists() else {"states": [], "seeds": [], "programs": []}
        write_json_atomic(meta, {"format": _FORMAT, "n": self.n, "preparation": self.preparation,
                           "states": [s for s in STATES if s in set(old["states"]) | set(self.states)],
                           "seeds": sorted(set(old["seeds"]) | set(self.seeds)),
                           "programs": list(dict.fromkeys(old["programs"] + self.programs))})

    def _update_index(self, entry: dict):
        entries = [e for e in self.index() if e["name"] != entry["name"]] + [entry]
        write_json_atomic(self.directory / "index.json", {"format": _FORMAT, "runs": entries})

    # ------------------------------------------------------------------ running
    def run(self, scheduler: str | None = None, *, workers: int | None = None, threads_per_worker: int = 1,
            progress: bool = True, log=print, client=None, stop_timeout: float = 300.0) -> list[dict]:
        """Run what is not finished; returns the index.  ``scheduler``: address of a running
        dask scheduler; otherwise a LocalCluster with ``workers`` processes (default: one per
        core), each grainlab process limited to ``threads_per_worker`` OpenMP threads.

        Ctrl-C or SIGTERM during the call: every running task is asked to checkpoint and stop,
        the call waits up to ``stop_timeout`` seconds for them and raises KeyboardInterrupt
        (:class:`~grainlab.dem.simulation.Terminated` for SIGTERM); the next call resumes."""
        from distributed import Client, LocalCluster

        self._save_meta()
        for sub in ("preparations", "runs"):
            (self.directory / sub).mkdir(parents=True, exist_ok=True)
        todo = [r for r in self.runs() if not self.run_file(r).exists()]
        # without loading programs a campaign prepares its initial states (Table 4.1 alone)
        prepare_only = [] if self.programs else [
            (s, seed) for s in self.states for seed in self.seeds if not self.prepared(s, seed)]
        if log:
            log(f"campaign {self.directory}: {len(self.runs())} runs, {len(self.runs()) - len(todo)} finished, "
                f"{len(todo)} to run" + (f"; {len(prepare_only)} preparations to run" if not self.programs else ""))
        if not todo and not prepare_only:
            return self.index()
        cluster = None
        own_client = client is None
        if client is None:
            if scheduler:
                client = Client(scheduler)
            else:
                cluster = LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1,
                                       processes=True, dashboard_address=":0")
                client = Client(cluster)
        directory = str(self.directory.resolve())
        running = {}                   # dask key -> (job key, future) of the tasks handed out, not collected
        try:
            client.register_plugin(StopOnSigterm(), name=StopOnSigterm.name)
            with sigterm_handler(_raise_terminated):
                self._schedule(client, directory, todo, prepare_only, threads_per_worker, progress, log, running)
        except KeyboardInterrupt:
            if running:
                self._stop_tasks(client, [future for _, future in running.values()], stop_timeout, log)
            raise
        finally:
            try:
                client.unregister_worker_plugin(StopOnSigterm.name)
            except Exception:          # workers already gone
                pass
            if own_client:
                client.close()
                if cluster is not None:
                    cluster.close()
        return self.index()

    def _stop_tasks(self, client, futures, timeout, log):
        """Ask the workers to checkpoint their running tasks and wait for the tasks to end."""
        from distributed import wait

        if log:
            log(f"stopping: asking {len(futures)} running task(s) to checkpoint (waiting up to {timeout:.0f} s)")
        try:
            client.run(request_stop)
            wait(futures, timeout=timeout)
        except Exception as err:       # a worker already gone: its periodic checkpoint stands
            if log:
                log(f"stopping: {type(err).__name__}: {err}")
        if log:
            for future in futures:
                try:
                    err = future.exception(timeout=30) if future.status == "error" else None
                except Exception as fetch_error:     # the scheduler or worker is gone
                    err = fetch_error
                outcome = str(err) if isinstance(err, RunInterrupted) else f"status {future.status}"
                log(f"stopping: {future.key}: {outcome}")

    def _schedule(self, client, directory, todo, prepare_only, threads_per_worker, progress, log, running):
        """Hand the jobs to dask as workers free up, collect results, index finished runs;
        ``running`` (the caller's, for a stop) holds the tasks handed out and not collected."""
        from distributed import as_completed

        # Jobs in order: every preparation before any loading program (Table 4.1 first), in
        # the thesis's order of states and then seeds.  A job is handed to dask only when a
        # worker thread is free: dask pre-assigns ready tasks (two per single-threaded worker)
        # and does not move a task queued behind an hour-long one (seen: LLi waited behind LLo
        # for 30 min at N = 4000 while the other worker idled).
        jobs = {}                  # key -> {"deps": [keys], "call": fn(dep results) -> future, "name"}
        # dask keys unique to this call: the scheduler may still hold the erred task of an earlier
        # call under the same key (a stopped run) and would hand back its error
        call = uuid.uuid4().hex[:8]

        def add_preparation(state, seed):
            key = ("prepare", state, seed)
            if key not in jobs:
                deps, basis = [], None
                if state in ("DLi", "DLo"):
                    deps = [add_preparation("DHi", seed)]
                    basis = str(self.preparation_file("DHi", seed).resolve().with_suffix(""))
                jobs[key] = {"deps": deps, "name": f"{state}_n{self.n}_s{seed} (preparation)",
                             "call": lambda _, state=state, seed=seed, basis=basis: client.submit(
                                 prepare_task, directory, state, self.n, seed, self.preparation,
                                 threads_per_worker, basis, key=f"prepare-{state}-n{self.n}-s{seed}-{call}",
                                 pure=False)}
            return key

        for r in todo:
            add_preparation(r.state, r.seed)
        for state, seed in prepare_only:
            jobs[add_preparation(state, seed)]["report"] = True
        for r in todo:
            jobs[("run", r.name)] = {
                "deps": [add_preparation(r.state, r.seed)], "name": r.name, "report": True,
                "call": lambda results, r=r: client.submit(program_task, directory, results[0], asdict(r),
                                                         threads_per_worker, key=f"run-{r.name}-{call}", pure=False)}
        reported = {k for k, j in jobs.items() if j.get("report")}
        bar = None
        if progress:
            from tqdm.auto import tqdm
            bar = tqdm(total=len(reported), unit="run", desc="oedometer campaign")
        slots = max(1, sum(client.nthreads().values()))
        waiting, results, failed = list(jobs), {}, {}   # failed: key -> message
        pool = as_completed()

        def finish(key, message=None):
            if message is not None:
                failed[key] = message
            if key in reported and bar is not None:
                bar.update(1)

        while waiting or running:
            for key in list(waiting):
                if len(running) >= slots:
                    break
                deps = jobs[key]["deps"]
                if any(d in failed for d in deps):
                    waiting.remove(key)
                    finish(key, f"{jobs[key]['name']}: not run, its preparation failed")
                elif all(d in results for d in deps):
                    waiting.remove(key)
                    fut = jobs[key]["call"]([results[d] for d in deps])
                    running[fut.key] = (key, fut)
                    pool.add(fut)
            if not running:
                break
            fut = next(pool)
            key, _ = running.pop(fut.key)
            job = jobs[key]
            try:
                results[key] = entry = fut.result()
            except Exception as err:      # one failed run does not stop the others
                finish(key, f"{job['name']}: {type(err).__name__}: {err}")
                if log:
                    log(f"FAILED {failed[key]}")
                continue
            finish(key)
            if key not in reported:
                continue
            if key[0] == "prepare":        # a preparation-only task: its files are the record
                if log:
                    log(f"prepared {job['name']}")
                continue
            self._update_index(entry)
            if log:
                wall = "" if entry["wall_time"] is None else f" in {entry['wall_time']:.0f} s"
                log(f"finished {entry['name']}{wall}")
        if bar is not None:
            bar.close()
        if failed:
            raise CampaignError(f"{len(failed)} of {len(jobs)} tasks failed (their checkpoints are kept; fix and "
                                "run again to resume them):\n" + "\n".join(failed.values()))

"""The SLURM profile, proven against a real single-node SLURM (Debian's slurm-wlm 22.05).

Run as root (CI does): ``make test`` (one pytest session with everything else) or ``make
test-slurm``, i.e. ``bash tests/slurm/install.sh && .venv/bin/pytest -m slurm
tests/test_slurm.py``.

- ``tests/slurm/start.sh`` starts munged, slurmctld and ``slurmd -N localhost`` with no
  accounting database (so the profile's ``slurm-status-command: squeue`` is the one that
  works) and ``MinJobAge=3600``; ``tests/slurm/stop.sh`` stops them afterwards.
- Every rule of the smoke workflow runs through ``snakemake --profile profiles/slurm`` in
  a copy of the repository (one case of each study, and every job that reads all cases;
  the other cases' files come from the session's ``--cores 2`` smoke run,
  conftest.smoke_run); every job must have gone through sbatch (the plugin's "submitted
  with SLURM jobid N" lines, the same ids COMPLETED in ``squeue --states=all`` and
  ``_slurm_rpc_submit_batch_job: JobId=N`` in the slurmctld log), and what it made must
  equal the local run's files.
- LAMMPS runs on 1 and 2 MPI ranks inside SLURM jobs.
- A rule that sleeps past a 1-minute limit must fail with SLURM's reason (TIMEOUT); a
  ``granflow simulate`` killed at its limit and retried resumes from its restart file.
  The two time limits run side by side (the sleeping job needs none of the CPU).

Nothing here is skipped: when SLURM cannot run, the fixture fails with the daemons' logs.
"""

from __future__ import annotations

import fcntl
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.slurm

REPO = Path(__file__).resolve().parents[1]
SLURM_SCRIPTS = REPO / "tests" / "slurm"
SNAKEMAKE = Path(sys.executable).parent / "snakemake"
SLURM_DIR = Path(os.environ.get("GRANFLOW_SLURM_DIR", "/tmp/granflow-slurm"))
CTLD_LOG = SLURM_DIR / "log" / "slurmctld.log"
SMOKE = "config/smoke.yaml"
SMOKE_LOG = "snakemake.log"  # conftest.smoke_run's output, in its work folder
# How long the smoke run may take through SLURM (status polling adds ~10-30 s per level).
SMOKE_TIMEOUT_S = int(os.environ.get("GRANFLOW_SLURM_SMOKE_TIMEOUT_S", "1800"))

SUBMITTED_RE = re.compile(r"Job (\d+) has been submitted with SLURM jobid (\d+)")
GROUP_SUBMITTED_RE = re.compile(r"Job ([0-9a-f-]{36}) has been submitted with SLURM jobid (\d+)")
RUN_ID_RE = re.compile(r"SLURM run ID: ([0-9a-f-]{36})")


def _env() -> dict[str, str]:
    """The environment of a user who activated the project's venv."""
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    return env


class _Background:
    """A command running in the background; its output goes to a log file (no pipe to fill)."""

    def __init__(self, cmd: list[str], cwd: Path, log: Path):
        self.cmd, self.log = cmd, log
        self.t0, self.t0_epoch = time.monotonic(), time.time()
        with open(log, "w") as fh:
            self.proc = subprocess.Popen(cmd, cwd=cwd, env=_env(), text=True,
                                         stdout=fh, stderr=subprocess.STDOUT)

    def wait(self, timeout: float) -> tuple[int, str, float]:
        """Wait until `timeout` s after the start; return (exit code, output, wall seconds
        from the start to the last line written, i.e. the exit, however late collected)."""
        try:
            rc = self.proc.wait(timeout=max(timeout - (time.monotonic() - self.t0), 1.0))
            tail = ""
        except subprocess.TimeoutExpired:
            self.stop()
            rc, tail = -999, f"\n[test_slurm] TIMEOUT after {timeout} s: {' '.join(self.cmd)}"
        wall = min(time.monotonic() - self.t0, self.log.stat().st_mtime - self.t0_epoch)
        return rc, self.log.read_text(errors="replace") + tail, wall

    def stop(self) -> None:
        """SIGTERM (Snakemake cancels its SLURM jobs with scancel), then SIGKILL after 30 s."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def _run(cmd: list[str], cwd: Path, timeout: float, log: Path) -> tuple[int, str, float]:
    """Run cmd in cwd; return (exit code, stdout+stderr, wall seconds); keep a log file."""
    return _Background(cmd, cwd, log).wait(timeout)


def _copy_repo(dest: Path) -> Path:
    """Copy the working tree (tracked + untracked, not ignored: no results/, .venv/)."""
    files = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
        cwd=REPO, check=True, stdout=subprocess.PIPE).stdout.decode().split("\0")
    for rel in filter(None, files):
        src = REPO / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)
    return dest


def _tail(text: str, n: int = 60) -> str:
    lines = [ln for ln in text.splitlines() if "RuntimeWarning" not in ln]
    return "\n".join(lines[-n:])


def _squeue_states(run_id: str) -> dict[str, str]:
    out = subprocess.run(
        ["squeue", "--states=all", "--noheader", "--format=%i|%T", "--name", run_id],
        check=True, stdout=subprocess.PIPE, text=True).stdout
    return dict(line.split("|", 1) for line in out.split())


def _slurm_selected(markexpr: str) -> bool:
    """Whether the -m expression itself selects a test marked only `slurm`: `-m slurm` and
    `-m "slurm or not slurm"` do; no -m, `-m "not slurm"` and `-m workflow` do not."""
    from _pytest.mark.expression import Expression

    return bool(markexpr) and Expression.compile(markexpr).evaluate(
        lambda name, **kwargs: name == "slurm")


@pytest.fixture(scope="module")
def slurm(request):
    """A running single-node SLURM; stopped at the end of the module.

    It starts and stops system daemons, so it runs only when asked for by marker
    (``-m slurm``, as ``make test-slurm`` does), and one session at a time: an exclusive
    lock on ``$GRANFLOW_SLURM_DIR.lock`` keeps a second pytest on the same machine from
    stopping the daemons under the first one's jobs.
    """
    if not _slurm_selected(request.config.getoption("markexpr", "") or ""):
        pytest.skip("starts real SLURM daemons (root): selected only by a -m expression "
                    "that selects `slurm`, as `make test` and `make test-slurm` pass")
    if os.geteuid() != 0:
        pytest.fail("the SLURM tests start munged/slurmctld/slurmd and write "
                    "/etc/slurm/slurm.conf: run them as root (CI does), e.g. "
                    "`sudo make test-slurm`")
    lock = open(f"{SLURM_DIR}.lock", "w")
    deadline = time.monotonic() + 3600
    while True:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            break
        except BlockingIOError:
            if time.monotonic() > deadline:
                pytest.fail(f"another SLURM test session holds {lock.name} for an hour")
            time.sleep(5)
    t0 = time.monotonic()
    proc = subprocess.run(["bash", str(SLURM_SCRIPTS / "start.sh")], text=True,
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    if proc.returncode != 0:
        subprocess.run(["bash", str(SLURM_SCRIPTS / "stop.sh")])
        lock.close()
        pytest.fail(f"tests/slurm/start.sh failed (exit {proc.returncode}):\n{proc.stdout}")
    print(f"SLURM started in {time.monotonic() - t0:.1f} s\n{proc.stdout}")
    try:
        yield
    finally:
        subprocess.run(["bash", str(SLURM_SCRIPTS / "stop.sh")], check=False)
        lock.close()


def test_node_is_idle_without_accounting(slurm):
    """The cluster the profile is proven on: one idle node, no slurmdbd, MinJobAge>=300."""
    state = subprocess.run(["sinfo", "-h", "-n", "localhost", "-o", "%T"],
                           check=True, stdout=subprocess.PIPE, text=True).stdout.split()
    assert state and state[0] in {"idle", "mixed", "allocated"}, state
    cfg = subprocess.run(["scontrol", "show", "config"], check=True,
                         stdout=subprocess.PIPE, text=True).stdout
    assert re.search(r"AccountingStorageType\s*=\s*accounting_storage/none", cfg)
    age = int(re.search(r"MinJobAge\s*=\s*(\d+)", cfg).group(1))
    assert age >= 300, f"MinJobAge={age}: squeue would forget finished jobs too early"


def _assert_went_through_sbatch(out: str, log_offset: int) -> list[str]:
    """Every non-local job was submitted by sbatch and COMPLETED; return the SLURM ids."""
    run_id = RUN_ID_RE.search(out)
    assert run_id, "no 'SLURM run ID' line: did the slurm executor run?\n" + _tail(out)
    submitted = {smk: sl for smk, sl in SUBMITTED_RE.findall(out)}
    assert submitted, "no job was submitted to SLURM\n" + _tail(out)
    finished = re.findall(r"Finished jobid: (\d+) \(Rule: (\w+)\)", out)
    local = set(re.findall(r"^localrule (\w+):", out, flags=re.M))
    # a group job (a case's parse + coarse_grain) is one sbatch job with a UUID; its
    # members are listed, indented, under "Group job <name> (jobs in lexicogr. order):"
    members = set(re.findall(r"^ {8}jobid: (\d+)$", out, flags=re.M))
    groups = GROUP_SUBMITTED_RE.findall(out)
    n_group_jobs = len(re.findall(r"Group job \w+ \(jobs in", out))
    assert len(groups) == n_group_jobs, (
        f"{n_group_jobs} group jobs but {len(groups)} group submissions to SLURM")
    assert not members or groups, "group members ran but no group job went through sbatch"
    remote_finished = {j for j, rule in finished if rule not in local and j not in members}
    assert remote_finished == set(submitted), (
        f"jobs finished without a SLURM job id: {sorted(remote_finished - set(submitted))}")
    slurm_ids = sorted(list(submitted.values()) + [sl for _, sl in groups], key=int)
    states = _squeue_states(run_id.group(1))
    assert {i: states.get(i) for i in slurm_ids} == {i: "COMPLETED" for i in slurm_ids}
    with open(CTLD_LOG, errors="replace") as fh:
        fh.seek(log_offset)
        ctld = fh.read()
    accepted = set(re.findall(r"_slurm_rpc_submit_batch_job: JobId=(\d+)", ctld))
    assert set(slurm_ids) <= accepted, (
        f"slurmctld never accepted these batch jobs: {sorted(set(slurm_ids) - accepted)}")
    return slurm_ids


def _log_offset() -> int:
    return CTLD_LOG.stat().st_size if CTLD_LOG.exists() else 0


def _compare_runs(a: Path, b: Path, cases: set[str] | None = None) -> list[str]:
    """Assert the smoke outputs of two runs are equal; return the compared paths.

    cases: the case folders to compare (`<study>/<case>` below results/runs; all of a's
    when None), and always the datasets.

    Exactly (bytes): case.yaml, in.lmp -- rendered from config, no clock in them.
    Exactly (values): thermo.parquet, particles.parquet, contacts.parquet, profiles.nc,
    dataset.nc (less its measured wall times) -- the same lmp binary on the same number of MPI ranks with a fixed seed
    is bit-for-bit reproducible, and everything downstream is deterministic numpy/numba.
    log.lammps differs in its timing lines, so only its thermo table (thermo.parquet)
    is compared. The trained model is only checked to exist (torch thread scheduling).
    """
    import pandas as pd
    import xarray as xr

    compared = []
    runs_a = a / "results" / "runs"
    assert runs_a.is_dir(), f"no results/runs in {a}"
    for fa in sorted(runs_a.rglob("*")):
        if not fa.is_file():
            continue
        rel = fa.relative_to(a)
        fb = b / rel
        if cases is not None and "/".join(fa.relative_to(runs_a).parts[:2]) not in cases:
            continue
        if fa.name in {"case.yaml", "in.lmp"}:
            assert fb.is_file(), f"{rel} missing in the local run"
            assert fa.read_bytes() == fb.read_bytes(), f"{rel} differs"
        elif fa.suffix == ".parquet":
            assert fb.is_file(), f"{rel} missing in the local run"
            pd.testing.assert_frame_equal(pd.read_parquet(fa), pd.read_parquet(fb),
                                          check_exact=True, obj=str(rel))
        elif fa.suffix == ".nc":
            assert fb.is_file(), f"{rel} missing in the local run"
            with xr.open_dataset(fa) as da, xr.open_dataset(fb) as db:
                xr.testing.assert_equal(da, db)
        else:
            continue
        compared.append(str(rel))
    for rel in ["results/dataset/dataset.nc", "results/dataset/dataset_fine.nc"]:
        assert (a / rel).is_file() and (b / rel).is_file(), f"{rel} missing"
        with xr.open_dataset(a / rel) as da, xr.open_dataset(b / rel) as db:
            # dem_wall_s is each case's measured LAMMPS wall time: a timing, not a result
            assert (da["dem_wall_s"] > 0).all() and (db["dem_wall_s"] > 0).all()
            xr.testing.assert_equal(da.drop_vars("dem_wall_s"), db.drop_vars("dem_wall_s"))
        compared.append(rel)
    assert any(p.endswith("in.lmp") for p in compared), compared
    return compared


def _one_case_per_study(runs: Path) -> set[str]:
    """The first case (in name order) of every study below a results/runs folder."""
    first = {}
    for case_yaml in sorted(runs.glob("*/*/case.yaml")):
        study, case = case_yaml.parent.relative_to(runs).parts
        first.setdefault(study, f"{study}/{case}")
    return set(first.values())


def _seed_results(local: Path, dest: Path, rerun: set[str]) -> None:
    """Copy the local run's per-case files (run folder, benchmark files; mtimes kept) of
    every case not in rerun into dest/results. Nothing else is copied: the rerun cases,
    the dataset, the model, the reports and the page are left for the run to make."""
    res = local / "results"
    for f in sorted(res.rglob("*")):
        rel = f.relative_to(res).parts
        if not f.is_file():
            continue
        if rel[0] == "runs" and len(rel) >= 4:  # runs/<study>/<case>/...
            case = "/".join(rel[1:3])
        elif rel[0] == "benchmarks" and len(rel) == 4:  # benchmarks/<rule>/<study>/<case>.tsv
            case = f"{rel[2]}/{Path(rel[3]).stem}"
        else:
            continue
        if case not in rerun:
            (dest / "results" / Path(*rel)).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(f, dest / "results" / Path(*rel))


def _rules_run(out: str) -> list[str]:
    """The rules of every job a Snakemake log says finished (group members included)."""
    return sorted(re.findall(r"Finished jobid: \d+ \(Rule: (\w+)\)", out))


def test_smoke_through_slurm_equals_local_run(slurm, smoke_run, tmp_path):
    """`snakemake --profile profiles/slurm` runs every rule of the smoke workflow via sbatch,
    with the outputs of the `--cores 2` run of the same working tree (conftest.smoke_run:
    the session's one local smoke run, which `make test` shares with test_workflow and the
    others).

    Through SLURM go one case of every study (every flow: simulate, parse and
    coarse-graining, the fine grid, the run-history plot) and every job that reads all
    cases (both datasets, the checks, training, prediction, the page); the other cases'
    files are the local run's, copied with their times, so Snakemake has nothing to do for
    them. The case files made through SLURM and both datasets must equal the local ones.
    """
    assert (REPO / "Snakefile").is_file() and (REPO / SMOKE).is_file(), (
        f"the smoke workflow is not there yet: {REPO / 'Snakefile'}, {REPO / SMOKE}")
    local_log = (smoke_run / SMOKE_LOG).read_text()
    assert "Finished jobid" in local_log and not SUBMITTED_RE.search(local_log), (
        _tail(local_log))
    via_slurm = _copy_repo(tmp_path / "slurm")
    rerun = _one_case_per_study(smoke_run / "results" / "runs")
    assert len(rerun) == len(yaml_load(REPO / SMOKE)["studies"]), rerun
    _seed_results(smoke_run, via_slurm, rerun)

    offset = _log_offset()
    rc, out, wall = _run(
        [str(SNAKEMAKE), "--profile", "profiles/slurm", "--configfile", SMOKE,
         # the first status query sooner than the profile's 20 s: a shorter test
         "--slurm-init-seconds-before-status-checks", "5"],
        cwd=via_slurm, timeout=SMOKE_TIMEOUT_S, log=tmp_path / "slurm.log")
    assert rc == 0, f"smoke via SLURM failed (exit {rc}, {wall:.0f} s):\n{_tail(out)}"
    ids = _assert_went_through_sbatch(out, offset)
    print(f"smoke via SLURM: {len(ids)} sbatch jobs in {wall:.0f} s")

    # every rule the local run ran, and each per-case rule once per rerun case only
    ran, ran_local = _rules_run(out), _rules_run(local_log)
    assert set(ran) == set(ran_local), (sorted(set(ran_local) - set(ran)), _tail(out))
    assert ran.count("simulate") == len(rerun), (ran, rerun)
    assert ran_local.count("simulate") > len(rerun), ran_local

    compared = _compare_runs(via_slurm, smoke_run, cases=rerun)
    print(f"equal in both runs: {len(compared)} files of {sorted(rerun)} and the datasets")


def test_mpi_ranks_through_slurm(slurm, tmp_path):
    """granflow's lmp launcher on 1 and 2 ranks inside SLURM jobs (sbatch --ntasks=N)."""
    offset = _log_offset()
    rc, out, wall = _run(
        [str(SNAKEMAKE), "-s", str(SLURM_SCRIPTS / "mpi" / "Snakefile"),
         "--profile", str(REPO / "profiles" / "slurm"),
         "--slurm-init-seconds-before-status-checks", "5"],
        cwd=tmp_path, timeout=600, log=tmp_path / "mpi.log")
    logs = "\n".join(f"--- {p}\n{p.read_text()[-1500:]}"
                     for p in sorted(tmp_path.glob("logs/slurm/**/*.log")))
    assert rc == 0, f"exit {rc} after {wall:.0f} s:\n{_tail(out)}\n{logs}"
    _assert_went_through_sbatch(out, offset)
    assert "--ntasks=2" in out or re.search(r"tasks=2\b", out)
    for case, n in {"one": 1, "two": 2}.items():
        text = (tmp_path / case / "log.lammps").read_text()
        assert re.search(rf"CPU use with {n} MPI tasks x 1 OpenMP threads", text), (
            f"{case}: expected {n} MPI tasks in log.lammps")
        assert re.search(rf"Loop time of \S+ on {n} procs", text)
    print(f"MPI through SLURM: {wall:.0f} s")


def test_time_limit_then_retry_resumes(slurm, timeout_workflow, tmp_path):
    """A `granflow simulate` killed by SLURM at its time limit (1 min) is retried
    (--retries 1) and the retry continues from the newest restart file, not step 0:
    at most one restart interval is computed twice, and the dump has every snapshot.
    (timeout_workflow: the time-limit test's job sleeps out its minute beside this one.)"""
    sys.path.insert(0, str(REPO / "tests"))
    from granflow.config.sweep import expand, write_case_yaml
    from granflow.lammps.render import restart_every

    from conftest import tiny_config

    # about 2.5 min of lmp alone on a quiet machine (74 s for t_steady 7.5 s, which a quiet
    # CI machine finished inside the time limit's 60-90 s), several minutes under load;
    # a restart file every few seconds of it
    cfg = tiny_config(t_prepare=0.02, t_steady=15.0, t_sample=4.5, n_snapshots=10,
                      restart_every_s=0.08)
    case = [c for c in expand(cfg) if c.study == "couette"][0]
    write_case_yaml(case, tmp_path / "case" / "case.yaml")
    t0 = time.monotonic()
    rc, out, wall = _run(
        [str(SNAKEMAKE), "-s", str(SLURM_SCRIPTS / "resume" / "Snakefile"),
         "--profile", str(REPO / "profiles" / "slurm"), "--retries", "1",
         "--slurm-init-seconds-before-status-checks", "5"],
        cwd=tmp_path, timeout=1500, log=tmp_path / "resume.log")
    assert rc == 0, f"exit {rc} after {wall:.0f} s:\n{_tail(out)}"
    m = re.search(r"SLURM-job '(\d+)' failed, SLURM status is: 'TIMEOUT'", out)
    assert m, "the first attempt did not hit its time limit:\n" + _tail(out)
    assert (tmp_path / "attempts.txt").read_text().split("\n")[:2] == [
        "attempt 1 min", "attempt 20 min"]
    run = yaml_load(tmp_path / "case" / "run.yaml")
    every = restart_every(case)
    assert len(run["segments"]) == 2, run["segments"]
    first, second = run["segments"]
    assert first["start_step"] == 0 and first["wall_s"] is None  # ran in the killed job
    assert second["start_step"] > 0 and second["restart"] == f"restart.{second['start_step']}"
    assert first["last_step"] - second["start_step"] <= every
    assert run["steps"] <= run["steps_computed"] <= run["steps"] + every  # a lower bound: see simulate
    from granflow.io.bindump import load_frames

    assert len(load_frames(tmp_path / "case" / "particles.bin")) == case.parameters["n_snapshots"]
    assert not (tmp_path / "case" / "checkpoint").exists()
    print(f"killed at step {first['last_step']} (TIMEOUT), resumed at {second['start_step']} "
          f"of {run['steps']}, interval {every}; {time.monotonic() - t0:.0f} s in all")


@pytest.fixture(scope="module")
def timeout_workflow(slurm, tmp_path_factory):
    """tests/slurm/timeout through the profile, started in the background.

    Its one job sleeps on one of the node's two CPUs until SLURM kills it at its 1-minute
    limit. test_time_limit_then_retry_resumes asks for this fixture, so that minute passes
    beside its own first attempt (a serial lmp on the other CPU) instead of after it;
    test_slurm_time_limit_fails_rule then collects the result. Stopped (scancel through
    Snakemake) at the end of the module if no test collected it.
    """
    work = tmp_path_factory.mktemp("timeout")
    job = _Background(
        [str(SNAKEMAKE), "-s", str(SLURM_SCRIPTS / "timeout" / "Snakefile"),
         "--profile", str(REPO / "profiles" / "slurm"),
         "--slurm-init-seconds-before-status-checks", "5"],
        cwd=work, log=work / "timeout.log")
    yield work, job
    job.stop()


def test_slurm_time_limit_fails_rule(timeout_workflow):
    """A job SLURM kills for its time limit fails the rule, with TIMEOUT in the message."""
    work, job = timeout_workflow
    rc, out, wall = job.wait(timeout=400)
    assert rc not in (0, -999), f"exit {rc} after {wall:.0f} s:\n{_tail(out)}"
    m = re.search(r"SLURM-job '(\d+)' failed, SLURM status is: 'TIMEOUT'", out)
    assert m, "Snakemake's error does not carry SLURM's TIMEOUT:\n" + _tail(out)
    assert "Error in rule overslept" in out
    state = _squeue_states(RUN_ID_RE.search(out).group(1))
    assert state.get(m.group(1)) == "TIMEOUT", state
    ctld = CTLD_LOG.read_text(errors="replace")
    assert f"Time limit exhausted for JobId={m.group(1)}" in ctld
    assert not (work / "overslept.txt").exists()
    print(f"TIMEOUT detected, Snakemake failed {wall:.0f} s after its start")


def yaml_load(path: Path):
    import yaml

    return yaml.safe_load(path.read_text())

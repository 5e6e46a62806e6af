# Snakemake 9 profile for SLURM clusters (snakemake-executor-plugin-slurm, see
# pyproject/requirements). Use:  snakemake --profile profiles/slurm [--configfile ...]
# Run it from a login node inside the project's .venv (sbatch exports the environment,
# so jobs find .venv/bin). Lines marked "SITE:" are the ones to adapt to your cluster.
# Proven on a single-node SLURM 22.05 without accounting by `make test-slurm`.

executor: slurm
jobs: 100                    # SITE: how many jobs Snakemake keeps queued/running at once
latency-wait: 60             # s to wait for outputs on a shared filesystem (NFS lag)
rerun-incomplete: true
printshellcmds: true
show-failed-logs: true

# Status queries. "squeue" works everywhere; "sacct" also reports *why* a job failed
# (per-step Reason) but needs slurmdbd accounting.
# SITE: set to sacct if `sacct -X` lists your jobs; with squeue keep MinJobAge >= 300
# (`scontrol show config | grep MinJobAge`) or finished jobs vanish before they are seen.
slurm-status-command: squeue
slurm-init-seconds-before-status-checks: 20  # first query after 20 s, then +10 s per idle round (max 180 s)
slurm-logdir: logs/slurm      # one log per SLURM job; kept when the job fails
# slurm-jobname-prefix: granflow        # SITE (optional)
# slurm-qos: normal                     # SITE (optional)

default-resources:
  # SITE: partition. Unset = the cluster's default partition. Uncomment and name yours:
  # slurm_partition: "compute"
  # SITE: account. Leave unset unless your site requires -A: setting it makes the plugin
  # validate it with sacctmgr/sshare, which fails on clusters without slurmdbd.
  # slurm_account: "myproject"
  runtime: 30                # minutes (sbatch -t)
  mem_mb: 2000               # MB per job (sbatch --mem)
  cpus_per_task: 1

# Per-rule resources. Values may be Python expressions of threads/attempt/input.
# simulate: the Snakefile sets tasks (MPI ranks) and mpi ("mpirun") per case when a case
# asks for more than one rank; each rank is one core, so cpus_per_task stays 1.
# The others are single-process (numba/torch threads = the rule's threads).
set-resources:
  simulate:
    runtime: 120             # SITE: longest DEM case in minutes
    mem_mb: 4000
    cpus_per_task: 1
  parse:
    runtime: 20
    mem_mb: 4000
    cpus_per_task: 1
  coarse_grain:
    runtime: 30
    mem_mb: 4000
    cpus_per_task: threads
  dataset:
    runtime: 20
    mem_mb: 4000
    cpus_per_task: 1
  train:
    runtime: 120             # SITE: add slurm_partition / gpu here for a GPU partition
    mem_mb: 8000
    cpus_per_task: threads
  report:
    runtime: 15
    mem_mb: 2000
    cpus_per_task: 1

# Snakemake 9 profile for SLURM clusters (snakemake-executor-plugin-slurm, pinned in
# requirements.txt).  Use:  snakemake --profile profiles/slurm [--configfile ...]
# Run it on a login node inside the project's .venv: sbatch exports the environment
# (--export=ALL) and jobs start the same .venv python. Lines marked "SITE:" are the ones
# to adapt to your cluster. Proven on a single-node SLURM 22.05 without accounting by
# `make test-slurm` (tests/test_slurm.py).

executor: slurm
jobs: 100                    # SITE: how many jobs Snakemake keeps queued/running at once
latency-wait: 60             # s to wait for outputs on a shared filesystem (NFS lag)
rerun-incomplete: true
printshellcmds: true
show-failed-logs: true

# Job status. "squeue" works on every cluster, with or without an accounting database,
# as long as finished jobs stay listed for a while: keep MinJobAge >= 300
# (`scontrol show config | grep MinJobAge`). SITE: if `sacct -X` lists your jobs, "sacct"
# also gives the per-step reason of a failure.
slurm-status-command: squeue
# First status query 20 s after a submission, then every 20 s, +10 s per round in which
# no job finished (at most 180 s). Lower it for tiny test workflows (the test uses 5).
slurm-init-seconds-before-status-checks: 20
slurm-logdir: logs/slurm      # one log per SLURM job; logs of failed jobs are kept
# slurm-jobname-prefix: granflow        # SITE (optional)
# slurm-qos: normal                     # SITE (optional)

# runtime (minutes, sbatch -t) and mem_mb (sbatch --mem) of each rule are set in the
# workflow (workflow/rules/*.smk); these defaults cover the rules that set none.
# cpus_per_task, when not set, is the rule's threads.
default-resources:
  # SITE: partition. Unset = the cluster's default partition. Uncomment and name yours:
  # slurm_partition: "compute"
  # SITE: account. Leave unset unless your site requires -A: when set, the plugin checks
  # it with sacctmgr/sshare and stops with an error on clusters without slurmdbd.
  # slurm_account: "myproject"
  runtime: 30
  mem_mb: 2000

set-resources:
  # LAMMPS: one core per MPI rank. The rule sets tasks=<ranks> (sbatch --ntasks) and, for
  # more than one rank, mpi="mpirun"; its threads (= ranks, for --cores runs) must not
  # become cpus-per-task too, or N ranks would ask for N*N cores.
  simulate:
    cpus_per_task: 1
    # runtime: 240            # SITE: a cluster-sized sweep's longest case, in minutes
  simulate_contacts:
    cpus_per_task: 1
  # SITE examples: more time for a bigger sweep, a GPU partition for training.
  # coarse_grain:
  #   runtime: 60
  # train:
  #   slurm_partition: "gpu"
  #   gpu: 1
  #   runtime: 240

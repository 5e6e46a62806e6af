# The workflow profile Snakemake 9 reads by itself (profiles/default, beside the Snakefile)
# for every run of this workflow, whatever other --profile is given: a run that was killed
# (Snakemake itself, or a job) leaves incomplete outputs, which the same command run again
# redoes instead of stopping with IncompleteFilesException. A killed Snakemake also leaves
# its lock (.snakemake/locks): `make run` clears a dead run's lock itself
# (python -m granflow.cli.locks); a direct snakemake command says "Directory cannot be locked"
# and needs `snakemake --unlock` (same arguments) once.
rerun-incomplete: true

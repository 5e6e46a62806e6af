# Snakemake 9 profile for one machine:  snakemake --profile profiles/local
# (the same as `snakemake --cores 2` plus the settings below). Override on the command
# line, e.g. `--cores 8`.
cores: 2                     # all cores Snakemake may use at once (MPI ranks count as cores)
rerun-incomplete: true
printshellcmds: true
show-failed-logs: true
keep-going: false
resources:
  mem_mb: 8000               # total memory budget for concurrently running jobs

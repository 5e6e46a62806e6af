# granflow: LAMMPS DEM sweep -> parquet -> coarse-grained profiles -> dataset -> FNO closure,
# and the steady continuum solver's closures fitted, trained and scored (workflow/rules/solve.smk).
# Run: snakemake --cores 2            (config/config.yaml, the embedded default sweep)
#      snakemake --cores 2 --configfile config/smoke.yaml
from snakemake.utils import min_version

min_version("9.0")


configfile: "config/config.yaml"


report: "workflow/report/workflow.rst"


include: "workflow/rules/common.smk"


# cheap bookkeeping runs where Snakemake runs; on a cluster, a case's parse and
# coarse-graining jobs travel as one job (group "postprocess")
localrules:
    all,
    case_yaml,

include: "workflow/rules/simulate.smk"
include: "workflow/rules/parse.smk"
include: "workflow/rules/coarse_grain.smk"
include: "workflow/rules/convergence.smk"
include: "workflow/rules/ensemble.smk"
include: "workflow/rules/dataset.smk"
include: "workflow/rules/train.smk"
include: "workflow/rules/solve.smk"
include: "workflow/rules/report.smk"


rule all:
    default_target: True
    input:
        expand(f"{RESULTS}/runs/{{case}}/profiles.nc", case=CASE_NAMES),
        expand(f"{RESULTS}/runs/{{case}}/profiles.png", case=CASE_NAMES),
        f"{RESULTS}/reports/physics_checks.csv",
        f"{RESULTS}/index.html",  # the page to open first (rule index, granflow.page)
        # a convergence config studies cost against error; the closure trains on real sweeps
        CONVERGENCE_TARGETS if config.get("convergence") else CLOSURE_TARGETS + SOLVE_TARGETS,

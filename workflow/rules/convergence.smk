# Convergence study (granflow.convergence, docs/results/convergence.md): what every DEM
# choice costs and what it changes, against the most refined run of the same scene.
# Active only when the config has a `convergence:` block (config/convergence.yaml); the
# LAMMPS runs are ordinary cases of the config's studies, so simulate, parse and
# coarse_grain make them. Defines CONVERGENCE_TARGETS for `rule all` ([] otherwise).
from types import SimpleNamespace

from granflow import convergence as convergence_lib

CONVERGENCE = None
CONVERGENCE_TARGETS = []

# The CG-width variants' files: declared here once, by rule convergence_cg below.
CONVERGENCE_CG_PROFILES = f"{RESULTS}/convergence/{{scene}}/cg_width~{{width}}/profiles.nc"
CONVERGENCE_CG_PLOT = f"{RESULTS}/convergence/{{scene}}/cg_width~{{width}}/profiles.png"
CONVERGENCE_CG_BENCHMARK = f"{RESULTS}/benchmarks/convergence_cg/{{scene}}/cg_width~{{width}}.tsv"

if config.get("convergence"):
    # what the report reads, as the rules that write it declare it (granflow.convergence
    # receives these patterns and owns no path)
    CONVERGENCE_FILES = convergence_lib.Files(
        profiles=rules.coarse_grain.output.profiles,
        cg_profiles=CONVERGENCE_CG_PROFILES,
        cg_benchmark=CONVERGENCE_CG_BENCHMARK,
        benchmarks={"simulate": rules.simulate.benchmark, "parse": rules.parse.benchmark,
                    "coarse_grain": rules.coarse_grain.benchmark},
    )
    try:
        CONVERGENCE = convergence_lib.plan(config["convergence"], CASES, CONVERGENCE_FILES)
    except convergence_lib.ConvergenceError as exc:
        raise WorkflowError(str(exc)) from None
    CONVERGENCE_CG = {(j["scene"], j["width"]): j for j in CONVERGENCE["cg_jobs"]}
    CONVERGENCE_INPUTS = convergence_lib.plan_inputs(CONVERGENCE)
    CONVERGENCE_REPORTS = convergence_lib.report_paths(f"{RESULTS}/reports", CONVERGENCE["scenes"])
    CONVERGENCE_TARGETS = [CONVERGENCE_REPORTS[k] for k in
                           ("table", "recommendations", "recommendations_md", "pareto")]
    CONVERGENCE_TARGETS += list(CONVERGENCE_REPORTS["profiles"].values())

    def convergence_cg_inputs(wildcards):
        # the inputs rule coarse_grain reads for the reference case (coarse_grain.smk owns them)
        case = CONVERGENCE_CG[(wildcards.scene, wildcards.width)]["case"]
        return cg_inputs(SimpleNamespace(case=case))

    def convergence_cg_settings(wildcards):
        case = CONVERGENCE_CG[(wildcards.scene, wildcards.width)]["case"]
        return {**CASES[case].coarse_grain, "width_d": float(wildcards.width)}

    # The CG-width variants: the reference run's particles coarse-grained again at another
    # width (same script and settings as rule coarse_grain, only width_d differs), so the
    # width study costs no LAMMPS run.
    rule convergence_cg:
        input:
            unpack(convergence_cg_inputs),
        output:
            profiles=CONVERGENCE_CG_PROFILES,
            plot=CONVERGENCE_CG_PLOT,
        wildcard_constraints:
            scene=_alternation(sorted({j["scene"] for j in CONVERGENCE["cg_jobs"]})),
            width=r"[0-9][0-9.eE+-]*",
        params:
            cg=convergence_cg_settings,
            grid_refine=1,
        log:
            "logs/convergence_cg/{scene}/cg_width~{width}.log",
        benchmark:
            CONVERGENCE_CG_BENCHMARK
        threads: 2
        resources:
            runtime=20,
            mem_mb=4000,
        script:
            "../scripts/coarse_grain.py"

    # Errors against the refined runs, noise floor, costs -> the tables and the plots.
    # The benchmark files are inputs: the cost columns need every job to have run.
    rule convergence_report:
        input:
            profiles=CONVERGENCE_INPUTS["profiles"],
            benchmarks=CONVERGENCE_INPUTS["benchmarks"],
        output:
            table=CONVERGENCE_REPORTS["table"],
            recommendations=CONVERGENCE_REPORTS["recommendations"],
            recommendations_md=CONVERGENCE_REPORTS["recommendations_md"],
            pareto=report(CONVERGENCE_REPORTS["pareto"], caption="../report/convergence.rst",
                          category="Convergence"),
            profiles=[report(p, caption="../report/convergence.rst", category="Convergence")
                      for p in CONVERGENCE_REPORTS["profiles"].values()],
        params:
            plan=CONVERGENCE,
            profile_plots=CONVERGENCE_REPORTS["profiles"],
        log:
            "logs/convergence/report.log",
        benchmark:
            f"{RESULTS}/benchmarks/convergence/report.tsv"
        resources:
            runtime=20,
            mem_mb=4000,
        script:
            "../scripts/convergence.py"

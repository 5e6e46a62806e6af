# What users look at: the physics-check table, each case's run history, and
# results/index.html, the page to open first (granflow.checks, granflow.figures, granflow.page).


rule physics_checks:
    input:
        profiles=expand(f"{RESULTS}/runs/{{case}}/profiles.nc", case=CASE_NAMES),
        cases=expand(f"{RESULTS}/runs/{{case}}/case.yaml", case=CASE_NAMES),
    output:
        report(f"{RESULTS}/reports/physics_checks.csv", caption="../report/checks.rst",
               category="Checks"),
    log:
        "logs/physics_checks.log",
    script:
        "../scripts/physics_checks.py"


rule thermo_plot:
    input:
        thermo=f"{RESULTS}/runs/{{case}}/thermo.parquet",
        run=f"{RESULTS}/runs/{{case}}/run.yaml",
    output:
        report(f"{RESULTS}/runs/{{case}}/thermo.png", caption="../report/thermo.rst",
               category="Run histories", subcategory="{case}"),
    log:
        "logs/thermo_plot/{case}.log",
    resources:
        runtime=5,
        mem_mb=1000,
    script:
        "../scripts/thermo_plot.py"


def index_inputs(wildcards):
    inputs = expand(f"{RESULTS}/runs/{{case}}/{{f}}", case=CASE_NAMES,
                    f=["profiles.png", "thermo.png"])
    inputs.append(f"{RESULTS}/reports/physics_checks.csv")
    if config.get("convergence"):
        inputs += CONVERGENCE_TARGETS
    else:
        inputs += [f"{RESULTS}/model/{f}" for f in
                   ("metrics.json", "mu_I.png", "predictions.png", "training.png", "parity.png")]
        if SOLVE_TARGETS:
            inputs += SOLVE_TARGETS + [p for p in SOLVE_CASE_OUTPUTS if p.endswith(".png")]
    return inputs


rule index:
    input:
        index_inputs,
    output:
        f"{RESULTS}/index.html",
    params:
        results=RESULTS,
        cases=CASE_NAMES,
    log:
        "logs/index.log",
    script:
        "../scripts/index.py"

# Physics checks of every case's profiles, one table (granflow checks).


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

# Points run with several seeds -> one ensemble profile each (granflow.ensemble).
from granflow.dataset.ensemble import points as ensemble_points

ENSEMBLES = ensemble_points(CASE_NAMES)  # {point: [member cases]}, points with >= 2 seeds
ENSEMBLE_POINTS = list(ENSEMBLES)


wildcard_constraints:
    point=_alternation(ENSEMBLE_POINTS),


def ensemble_inputs(wildcards):
    members = ENSEMBLES[wildcards.point]
    return {
        "profiles": [f"{RESULTS}/runs/{m}/profiles{wildcards.grid}.nc" for m in members],
        "cases": [f"{RESULTS}/runs/{m}/case.yaml" for m in members],
        "runs": [f"{RESULTS}/runs/{m}/run.yaml" for m in members],
    }


rule ensemble:
    input:
        unpack(ensemble_inputs),
    output:
        profiles=f"{RESULTS}/ensembles/{{point}}/profiles{{grid}}.nc",
        case=f"{RESULTS}/ensembles/{{point}}/case{{grid}}.yaml",
    wildcard_constraints:
        grid="|_fine",
    log:
        "logs/ensemble/{point}{grid}.log",
    resources:
        runtime=5,
        mem_mb=1000,
    script:
        "../scripts/ensemble.py"

# Every case's profiles on a common normalised depth grid, with a split (granflow.dataset).


rule dataset:
    input:
        profiles=expand(f"{RESULTS}/runs/{{case}}/profiles{{{{grid}}}}.nc", case=CASE_NAMES),
        cases=expand(f"{RESULTS}/runs/{{case}}/case.yaml", case=CASE_NAMES),
        runs=expand(f"{RESULTS}/runs/{{case}}/run.yaml", case=CASE_NAMES),
        ensembles=expand(f"{RESULTS}/ensembles/{{point}}/profiles{{{{grid}}}}.nc", point=ENSEMBLE_POINTS),
    output:
        f"{RESULTS}/dataset/dataset{{grid}}.nc",
    wildcard_constraints:
        grid="|_fine",
    params:
        settings=lambda wc: config["dataset"],
        # the resolution study: profiles on a grid twice as fine, resampled on 2x as many xi
        n_xi=lambda wc: config["dataset"]["n_xi"] * (2 if wc.grid else 1),
    log:
        "logs/dataset/dataset{grid}.log",
    benchmark:
        f"{RESULTS}/benchmarks/dataset/dataset{{grid}}.tsv"
    resources:
        runtime=10,
        mem_mb=2000,
    script:
        "../scripts/dataset.py"

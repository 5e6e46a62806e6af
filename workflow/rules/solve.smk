# The steady continuum solver from parameters alone (granflow.solver.pipeline): its closures
# fitted on the training split of dataset.nc per fold (all, and one per left-out flow), the
# learned closure trained on each fold's NGF (the final fitting rule), then every case solved
# and scored. Settings: the config's solve section (workflow/schemas/config.schema.yaml).
from granflow.solver.pipeline import folds as solver_folds, n_members

SOLVE_FOLDS = solver_folds({c.flow for c in CASES.values()}, config["solve"])


wildcard_constraints:
    fold=_alternation(SOLVE_FOLDS),
    flow=_alternation([f[len("lofo_"):] for f in SOLVE_FOLDS if f != "all"]),


def solve_case_inputs(wildcards):
    return expand(f"{RESULTS}/runs/{{case}}/{{f}}", case=CASE_NAMES, f=["case.yaml", "profiles.nc"])


rule solve_fit:
    input:
        dataset=f"{RESULTS}/dataset/dataset.nc",
        runs=solve_case_inputs,
    output:
        f"{RESULTS}/solve/fits/{{fold}}/closures.json",
    params:
        settings=lambda wc: config["solve"],
    log:
        "logs/solve_fit/{fold}.log",
    benchmark:
        f"{RESULTS}/benchmarks/solve_fit/{{fold}}.tsv"
    threads: 1
    resources:
        runtime=20,
        mem_mb=2000,
    script:
        "../scripts/solve_fit.py"



def learned_models(fold):
    return [f"{RESULTS}/solve/fits/{fold}/learned_{k}.pt"
            for k in range(n_members(fold, config["solve"]))]


# the learned closure: the ensemble on the full fold (rule solve_train) and the members of
# each leave-one-flow-out fold (rule solve_train_lofo); one rule body, two member counts
rule solve_train:
    input:
        dataset=f"{RESULTS}/dataset/dataset.nc",
        closures=f"{RESULTS}/solve/fits/all/closures.json",
        runs=solve_case_inputs,
    output:
        models=learned_models("all"),
        record=f"{RESULTS}/solve/fits/all/learned.json",
    params:
        settings=lambda wc: config["solve"],
        fold="all",
    log:
        "logs/solve_train/all.log",
    benchmark:
        f"{RESULTS}/benchmarks/solve_train/all.tsv"
    threads: 1
    resources:
        runtime=30,
        mem_mb=2000,
    script:
        "../scripts/solve_train.py"


use rule solve_train as solve_train_lofo with:
    input:
        dataset=f"{RESULTS}/dataset/dataset.nc",
        closures=f"{RESULTS}/solve/fits/lofo_{{flow}}/closures.json",
        runs=solve_case_inputs,
    output:
        models=[f"{RESULTS}/solve/fits/lofo_{{flow}}/learned_{k}.pt"
                for k in range(config["solve"]["lofo_members"])],
        record=f"{RESULTS}/solve/fits/lofo_{{flow}}/learned.json",
    params:
        settings=lambda wc: config["solve"],
        fold=lambda wc: f"lofo_{wc.flow}",
    log:
        "logs/solve_train/lofo_{flow}.log",
    benchmark:
        f"{RESULTS}/benchmarks/solve_train/lofo_{{flow}}.tsv"


def solve_fold_inputs(wildcards):
    out = {}
    for fold in SOLVE_FOLDS:
        out[f"closures_{fold}"] = f"{RESULTS}/solve/fits/{fold}/closures.json"
        out[f"learned_{fold}"] = f"{RESULTS}/solve/fits/{fold}/learned.json"
        for k, path in enumerate(learned_models(fold)):
            out[f"model_{fold}_{k}"] = path
    return out


SOLVE_CASE_OUTPUTS = [f"{RESULTS}/solve/{c}.{ext}" for c in CASE_NAMES
                      for ext in ("nc", "comparison.json", "png")]


# every case solved from its case.yaml with every closure of the full fold and of the fold
# without its flow, scored against its profiles.nc
rule solve:
    input:
        unpack(solve_fold_inputs),
        dataset=f"{RESULTS}/dataset/dataset.nc",
        runs=solve_case_inputs,
    output:
        SOLVE_CASE_OUTPUTS,
        metrics=f"{RESULTS}/solve/solve_metrics.json",
    params:
        settings=lambda wc: config["solve"],
        folds={f: f"{RESULTS}/solve/fits/{f}" for f in SOLVE_FOLDS},
        cases=CASE_NAMES,
        outdir=f"{RESULTS}/solve",
        benchmarks=f"{RESULTS}/benchmarks",
    log:
        "logs/solve/solve.log",
    benchmark:
        f"{RESULTS}/benchmarks/solve/solve.tsv"
    threads: 1
    resources:
        runtime=20,
        mem_mb=2000,
    script:
        "../scripts/solve.py"


SOLVE_TARGETS = [f"{RESULTS}/solve/solve_metrics.json"] if config["solve"]["enabled"] else []

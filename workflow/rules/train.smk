# Fit the FNO closure and its baselines (granflow.train).


def train_inputs(wildcards):
    inputs = {"dataset": f"{RESULTS}/dataset/dataset.nc"}
    if config.get("resolution_study", True):
        inputs["fine"] = f"{RESULTS}/dataset/dataset_fine.nc"
    return inputs


rule train:
    input:
        unpack(train_inputs),
    output:
        model=f"{RESULTS}/model/model.pt",
        metrics=f"{RESULTS}/model/metrics.json",
        predictions=f"{RESULTS}/model/predictions.nc",
        mu_i=report(f"{RESULTS}/model/mu_I.png", caption="../report/mu_I.rst",
                    category="Closure"),
        profiles=report(f"{RESULTS}/model/predictions.png",
                        caption="../report/predictions.rst", category="Closure"),
        curves=report(f"{RESULTS}/model/training.png", caption="../report/training.rst",
                      category="Closure"),
        parity=report(f"{RESULTS}/model/parity.png", caption="../report/parity.rst",
                      category="Closure"),
    params:
        settings=lambda wc: config["train"],
        outdir=f"{RESULTS}/model",
    log:
        "logs/train/train.log",
    benchmark:
        f"{RESULTS}/benchmarks/train/train.tsv"
    threads: 2
    resources:
        runtime=30,
        mem_mb=4000,
    script:
        "../scripts/train.py"


# Forward use of the closure (granflow.predict): I, gamma_dot and vx of the test cases
# for the FNO and every baseline, beside the DEM's; per-case files <case>.nc beside these.
rule predict:
    input:
        model=f"{RESULTS}/model/model.pt",
        dataset=f"{RESULTS}/dataset/dataset.nc",
    output:
        metrics=f"{RESULTS}/predict/predict_metrics.json",
        figure=report(f"{RESULTS}/predict/velocity_profiles.png",
                      caption="../report/velocity.rst", category="Closure"),
    params:
        outdir=f"{RESULTS}/predict",
        splits=["test_interp", "test_extrap"],
    log:
        "logs/predict/predict.log",
    threads: 1
    resources:
        runtime=10,
        mem_mb=2000,
    script:
        "../scripts/predict.py"


CLOSURE_TARGETS = [f"{RESULTS}/model/metrics.json", f"{RESULTS}/predict/predict_metrics.json"]

# particles (+ contacts) -> steady depth profiles (granflow.profiles, numba kernels).


def cg_inputs(wildcards):
    inputs = {
        "particles": f"{RESULTS}/runs/{wildcards.case}/particles.parquet",
        "case": f"{RESULTS}/runs/{wildcards.case}/case.yaml",
    }
    if wildcards.case in CONTACT_CASES:
        inputs["contacts"] = f"{RESULTS}/runs/{wildcards.case}/contacts.parquet"
    return inputs


rule coarse_grain:
    group:
        "postprocess"
    input:
        unpack(cg_inputs),
    output:
        profiles=f"{RESULTS}/runs/{{case}}/profiles.nc",
        plot=report(
            f"{RESULTS}/runs/{{case}}/profiles.png",
            caption="../report/profiles.rst",
            category="Depth profiles",
            subcategory="{case}",
        ),
    params:
        cg=lambda wc: CASES[wc.case].coarse_grain,
        grid_refine=1,
    log:
        "logs/coarse_grain/{case}.log",
    benchmark:
        f"{RESULTS}/benchmarks/coarse_grain/{{case}}.tsv"
    threads: 2
    resources:
        runtime=20,
        mem_mb=4000,
    script:
        "../scripts/coarse_grain.py"


use rule coarse_grain as coarse_grain_fine with:
    # its own cluster job: in the case's group it would run beside coarse_grain, and a
    # group job asks for the sum of what its parallel members need (4 cores, 8 GB)
    group:
        "postprocess_fine"
    output:
        profiles=f"{RESULTS}/runs/{{case}}/profiles_fine.nc",
        plot=f"{RESULTS}/runs/{{case}}/profiles_fine.png",
    params:
        cg=lambda wc: CASES[wc.case].coarse_grain,
        grid_refine=2,
    log:
        "logs/coarse_grain_fine/{case}.log",
    benchmark:
        f"{RESULTS}/benchmarks/coarse_grain_fine/{{case}}.tsv"

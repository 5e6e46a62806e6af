# LAMMPS dumps (particles.bin: binary; contacts.dump: text) -> parquet (granflow.parse).


rule parse:
    group:
        "postprocess"
    input:
        dump=f"{RESULTS}/runs/{{case}}/particles.bin",
        case=f"{RESULTS}/runs/{{case}}/case.yaml",
        run=f"{RESULTS}/runs/{{case}}/run.yaml",
    output:
        particles=f"{RESULTS}/runs/{{case}}/particles.parquet",
    wildcard_constraints:
        case=_alternation(PLAIN_CASES),
    log:
        "logs/parse/{case}.log",
    benchmark:
        f"{RESULTS}/benchmarks/parse/{{case}}.tsv"
    resources:
        runtime=20,
        mem_mb=2000,
    script:
        "../scripts/parse.py"


use rule parse as parse_contacts with:
    input:
        dump=f"{RESULTS}/runs/{{case}}/particles.bin",
        contacts=f"{RESULTS}/runs/{{case}}/contacts.dump",
        case=f"{RESULTS}/runs/{{case}}/case.yaml",
        run=f"{RESULTS}/runs/{{case}}/run.yaml",
    output:
        particles=f"{RESULTS}/runs/{{case}}/particles.parquet",
        contacts=f"{RESULTS}/runs/{{case}}/contacts.parquet",
    wildcard_constraints:
        case=_alternation(CONTACT_CASES),

# Render the LAMMPS input of each case and run lmp on it. A simulate job killed (a
# SLURM time limit, a node failure) leaves runs/<case>/checkpoint/ behind, which no rule
# declares: its retry (--retries) or the next run continues from the newest restart file.


rule case_yaml:
    output:
        f"{RESULTS}/runs/{{case}}/case.yaml",
    params:
        record=case_record,
    log:
        "logs/case_yaml/{case}.log",
    script:
        "../scripts/case_yaml.py"


rule simulate:
    input:
        case=f"{RESULTS}/runs/{{case}}/case.yaml",
        templates=templates_of,
    output:
        lmp_input=f"{RESULTS}/runs/{{case}}/in.lmp",
        lammps_log=f"{RESULTS}/runs/{{case}}/log.lammps",
        thermo=f"{RESULTS}/runs/{{case}}/thermo.parquet",
        run=f"{RESULTS}/runs/{{case}}/run.yaml",
        particles=temp(f"{RESULTS}/runs/{{case}}/particles.bin"),
        trajectory=f"{RESULTS}/runs/{{case}}/trajectory.dump.gz",
    wildcard_constraints:
        case=_alternation(PLAIN_CASES),
    params:
        contacts=False,
    log:
        "logs/simulate/{case}.log",
    benchmark:
        f"{RESULTS}/benchmarks/simulate/{{case}}.tsv"
    threads: ranks_of
    resources:
        tasks=ranks_of,
        mpi=lambda wc: "mpirun" if ranks_of(wc) > 1 else "",
        runtime=60,
        mem_mb=2000,
    script:
        "../scripts/simulate.py"


use rule simulate as simulate_contacts with:
    output:
        lmp_input=f"{RESULTS}/runs/{{case}}/in.lmp",
        lammps_log=f"{RESULTS}/runs/{{case}}/log.lammps",
        thermo=f"{RESULTS}/runs/{{case}}/thermo.parquet",
        run=f"{RESULTS}/runs/{{case}}/run.yaml",
        particles=temp(f"{RESULTS}/runs/{{case}}/particles.bin"),
        trajectory=f"{RESULTS}/runs/{{case}}/trajectory.dump.gz",
        contacts=temp(f"{RESULTS}/runs/{{case}}/contacts.dump"),
    wildcard_constraints:
        case=_alternation(CONTACT_CASES),
    params:
        contacts=True,

"""Write case.yaml: the fully resolved parameters and derived quantities of one case
(granflow.config.case: the record the rule's params carry, written atomically)."""
from pathlib import Path

from granflow.config.case import Case

out = Path(snakemake.output[0])
Case.from_dict(snakemake.params.record, f"rule case_yaml ({snakemake.wildcards.case})").to_yaml(out)
Path(snakemake.log[0]).write_text(f"wrote {out}\n")

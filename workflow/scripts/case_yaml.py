"""Write case.yaml: the fully resolved parameters and derived quantities of one case."""
from pathlib import Path

import yaml

out = Path(snakemake.output[0])
tmp = out.with_suffix(".yaml.tmp")
tmp.write_text(yaml.safe_dump(snakemake.params.record, sort_keys=False))
tmp.replace(out)
Path(snakemake.log[0]).write_text(f"wrote {out}\n")

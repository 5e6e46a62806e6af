"""Write case.yaml: the fully resolved parameters and derived quantities of one case."""
import sys
from pathlib import Path

import yaml

sys.stderr = open(snakemake.log[0], "w")
out = Path(snakemake.output[0])
tmp = out.with_suffix(".yaml.tmp")
tmp.write_text(yaml.safe_dump(snakemake.params.record, sort_keys=False))
tmp.replace(out)

"""`granflow train`: the command line of `granflow.closure.train`."""

from __future__ import annotations

import argparse
import json

from granflow import yamlsafe
from granflow.closure import train
from granflow.closure.config import DEFAULT_CONFIG
from granflow.closure.train import run
from granflow.errors import report


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="granflow train", description=train.__doc__.split("\n")[0])
    ap.add_argument("dataset")
    ap.add_argument("-o", "--output", required=True, help="output folder (results/model/)")
    ap.add_argument("--config", default=None, help="train.json|yaml (keys: %s)" % ", ".join(DEFAULT_CONFIG))
    ap.add_argument("--fine-dataset", default=None, help="same cases on a 2x finer grid")
    a = ap.parse_args(argv)
    try:
        cfg = {}
        if a.config:
            if a.config.endswith(".json"):
                with open(a.config) as fh:
                    cfg = json.load(fh)
            else:  # bounded: size, UTF-8, depth, aliases (granflow.yamlsafe)
                cfg = yamlsafe.load_file(a.config, "train config") or {}
    except (OSError, ValueError) as exc:  # bad input: exit 2, one line
        return report("granflow train", exc)
    return run(a.dataset, a.output, cfg, fine_dataset=a.fine_dataset)


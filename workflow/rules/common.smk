# Helpers that turn the config into cases, wildcards and inputs.
import re

from granflow.config import schema as settings
from granflow.lammps.render import template_files, templates_dir, wants_contacts
from granflow.config.sweep import ConfigError, expand as expand_cases


# every check of the config (each expanded case included) runs here, before any job;
# then the schema (the one owner of every default) fills the defaults of every section,
# so the rules pass complete settings to the library
try:
    CASES = {c.name: c for c in expand_cases(config)}
except ConfigError as exc:
    raise WorkflowError(str(exc)) from None
config.update(settings.fill(config))

RESULTS = config.get("results", "results")
CASE_NAMES = list(CASES)
CONTACT_CASES = [n for n, c in CASES.items() if wants_contacts(c)]
PLAIN_CASES = [n for n in CASE_NAMES if n not in CONTACT_CASES]
# an alternation that never matches, for an empty list
_never = "(?!x)x"


def _alternation(names):
    return "|".join(re.escape(n) for n in names) or _never


wildcard_constraints:
    case=_alternation(CASE_NAMES),


def case_of(wildcards):
    return CASES[wildcards.case]


def case_record(wildcards):
    """case.yaml's record as plain data: a params entry, so a changed config reruns it (a
    coarse-graining setting other than the stress method is not in it: the coarse_grain
    rule's params carry those, and only that rule reruns)."""
    return CASES[wildcards.case].simulation().to_yaml_dict()


def templates_of(wildcards):
    """The Jinja templates a case's inputs are rendered from (the flow's, and the integration
    check's collision.lmp.j2): a changed template reruns the case."""
    return [str(p) for p in template_files(CASES[wildcards.case].flow)] + [
        str(templates_dir() / "collision.lmp.j2")]


def ranks_of(wildcards):
    return int(CASES[wildcards.case].parameters.get("ranks", 1))

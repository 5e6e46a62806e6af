"""What a config means: its schema and defaults, the sweep of cases, one case's record.

Modules:
  schema    the config schema: the one owner of every default and every check of a config
  sweep     validation, expansion into cases, case names, derived contact quantities
  case      the case record: one case's resolved parameters and derived quantities (case.yaml)
  basepack  the chute's amorphous rough base (random sequential adsorption): its grains are
            part of a case's derived geometry (particle count), so it sits with the config

Import a module itself (`from granflow.config import schema`); the package imports none of them,
so that importing one does not load the others."""

__all__ = ["schema", "sweep", "case", "basepack"]

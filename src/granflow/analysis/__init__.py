"""Judging runs and profiles: steadiness, physics checks, structure, agitation.

Modules:
  stationarity  is a run steady: autocorrelation time, statistical inefficiency, drift test
  checks        physics checks of steady depth profiles
  structure     Steinhardt bond order q6 and the crystalline fraction
  agitation     granular temperature at a lateral scale

Import a module itself (`from granflow.analysis import stationarity`); the package imports none of them,
so that importing one does not load the others."""

__all__ = ["stationarity", "checks", "structure", "agitation"]

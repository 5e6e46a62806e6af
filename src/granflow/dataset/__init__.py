"""The training dataset: every case's profiles on one depth grid, seeds pooled.

Modules:
  build     every case's profiles.nc -> dataset.nc (depth grid, wall layers, splits)
  ensemble  the seeds of one parameter point -> an ensemble profile

Import a module itself (`from granflow.dataset import build`); the package imports none of them,
so that importing one does not load the others."""

__all__ = ["build", "ensemble"]

"""Running LAMMPS: the input of a case, the lmp command line, the run and its checks.

Modules:
  runner     which lmp and mpirun, their command line and environment (ground floor)
  render     Jinja rendering of the LAMMPS input of one case (templates/)
  collision  whether the time step integrates one binary collision accurately
  simulate   running lmp for one case, thermo output, failure detection, the steady control

Import a module itself (`from granflow.lammps import runner`); the package imports none of them,
so that importing one does not load the others."""

__all__ = ["runner", "render", "collision", "simulate"]

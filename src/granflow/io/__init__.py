"""Reading and writing files: LAMMPS dumps, parquet, snapshots, NetCDF and its CF metadata.

Modules:
  textdump   LAMMPS text dump frames: splitting, headers, number blocks, diagnosis
  bindump    LAMMPS binary dump frames (the workflow's particles.bin)
  dumpcheck  checks of the values of parsed particle frames
  parquet    the parquet files of the data contract: schemas, the atomic writer, metadata
  contacts   the pair-force dump -> contacts.parquet
  parse      LAMMPS dumps -> particles.parquet / contacts.parquet (the parse stage)
  snapshots  particle and contact snapshots read a few frames at a time
  netcdf     writing a small Dataset as netCDF4, definitions before data
  cf         CF-1.11 metadata of every NetCDF file granflow writes

Import a module itself (`from granflow.io import textdump`); the package imports none of them,
so that importing one does not load the others."""

__all__ = ["textdump", "bindump", "dumpcheck", "parquet", "contacts", "parse", "snapshots", "netcdf", "cf"]

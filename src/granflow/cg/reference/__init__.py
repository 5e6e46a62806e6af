"""Independent reference implementations of the coarse-graining: slow, simple, and not
used by the workflow. Tests compare the numba kernels and the streamed stage against them;
benchmarks time against them.

Modules:
  numpy_twin  plain numpy twins of the numba kernels (vectorised, textbook erf forms)
  pairwise    the contact sums as a loop over contacts
  inmemory    the whole-table coarse-graining (every snapshot in one table), the twin of
              the streamed `granflow.cg.profiles.coarse_grain`
"""

__all__ = ["numpy_twin", "pairwise", "inmemory"]

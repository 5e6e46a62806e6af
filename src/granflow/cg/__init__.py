"""Coarse-graining kernels (numba) for 1-D depth profiles of periodic-in-x,y DEM data.

Everything resolves along z only; x and y are periodic and integrated out, so every sum
below is divided by the area A = Lx*Ly by the caller (`granflow.cg.profiles`). References:
Goldhirsch (2010) Granular Matter 12:239; Weinhart, Thornton, Luding & Bokhove (2012)
Granular Matter 14:289; MercuryDPM `Kernel/CG`.

Three orthogonal pieces
-----------------------
1. **Kernels** (functions of u = z - z_i). Each kernel is three small numba functions:
   its CDF Phi(u), the antiderivative of the CDF Phi2(u) = int_{-inf}^u Phi, and the
   derivative of the density phi'(u). Width convention (MercuryDPM's): `width` w is
     * `gaussian`: the standard deviation; cut at c = `cutoff`*w (default 3) and
       renormalised by erf(c/(sqrt(2) w)); Phi clipped to [0, 1];
     * `lucy`: the cutoff (support radius) c = w, phi(u) = 5/(4c) (1+3q)(1-q)^3,
       q = |u|/c; standard deviation 0.309 w;
     * `heaviside`: plain bins of width w (a point kernel averaged over a bin, below).
   `Kernel.cutoff` is the support radius in widths (3, 1, 0.5).
2. **Grid representation** (the "window"). The value stored at grid point z_k is the CG
   field averaged over the window [z_k - h/2, z_k + h/2]:
       f_k = (1/h) int f dz = sum_i a_i [Phi(z_k + h/2 - z_i) - Phi(z_k - h/2 - z_i)] / h.
   Smooth kernels use h = dz (cell averages; equivalent to the point CG with the kernel
   convolved with a box of width dz, variance w^2 + dz^2/12). `heaviside` is the delta
   kernel (Phi = step) with h = w = n dz, i.e. overlapping plain bins of width w sampled
   every dz. In both cases sum_k f_k dz = int f dz *exactly* (the CDFs telescope), so
   mass and the global stress integral hold to round-off for every kernel, including the
   cut Gaussian, whose point-sampled grid sums would err by ~1e-3 from the jump at the
   cut. The grid spans the whole support of every particle and contact.
3. **Field sums** (per snapshot, parallel over snapshots with `prange`):
   * `particle_sums`: any set of per-particle quantities a_i (mass, momentum, m v v,
     volume, stress/atom, ...) spread from the particle centre with one kernel
     evaluation shared by all quantities. `volume` weighting replaces the centre by the
     sphere's volume profile 3(R^2 - s^2)/(4R^3) (each sphere split by its slices along
     z): exact for `heaviside` (the sphere's cumulative volume is a cubic), Gauss-Legendre
     quadrature (`N_QUAD_VOLUME` nodes, weights (3/4)(1-x^2) g_n that sum to 1, so mass
     stays exact) for the smooth kernels.
   * `cell_momentum_sums`: sum_c |J_c|^2 / M_c over lateral cells c of the plane (J_c, M_c:
     the same weights' sums of m v and m of the grains in cell c), for T_cell.
   * `contact_sums`: the closed-form line integral along each branch vector,
         sigma^c_ab(z) = -(1/A) sum_pairs f_a r_b psi(z),  r_z psi = Phi(z-z_j) - Phi(z-z_i),
     window-averaged with Phi2; for b = x, y and |r_z| < 1e-3 (kernel scale) the expansion
     psi = phi(u_m) + (r_z^2/24) phi''(u_m), u_m = z - (z_i+z_j)/2 (cg.md B).
     Component order: xx yy zz xy xz yz, where sigma_ab uses f_a r_b (first index = force,
     second = the branch-vector / derivative direction, so the steady balance reads
     d sigma_az/dz + rho g_a = 0). r_z = z_i - z_j is taken from the particle heights
     (z is not periodic), r_x and r_y from the contact's minimum-image branch vector.
   Speed: per snapshot each particle's lattice values (window weights, windowed CDF G)
   come from a Chebyshev table in its fractional grid offset (`lattice_table`, exact to
   ~1e-15) and are shared by all fields and all of its contacts; `prange` runs over
   snapshots (deterministic sums, no per-thread buffers). The contact sums use the
   per-particle form: since every pair term is linear in G(z - z_j) - G(z - z_i),
   -sum_pairs c_ab (G_j - G_i) = sum_p C_p,ab G_p with C_p = sum_{i=p} c - sum_{j=p} c,
   c_ab = f_a r_b / r_z (= f_a for b = z, so C_p,az is p's total contact force, cg.md
   identity 1). Contacts are only scattered into C_p; the lattice work (6 components) is
   one pass over particles, not over contacts (`_contact_sums_pairwise` keeps the pairwise
   loop as the reference, tests/cg_pairwise_reference.py).

All sums here are raw (not divided by A). fastmath is off so that the numpy twins in
tests/cg_numpy_twin.py agree to 1e-12.

Modules: `granflow.cg.kernels` (the kernel registry, its numba functions, `Kernel`,
`make_kernel`), `granflow.cg.lattice` (the Chebyshev lattice tables), `granflow.cg.sums`
(the grid, the particle and contact sums). This package re-exports their public names.
The coarse-graining stage built on them: `granflow.cg.stream` (the streamed passes over
snapshots), `granflow.cg.profiles` (particles.parquet -> profiles.nc) and
`granflow.cg.profilemath` (the shared vocabulary of depth profiles); import those
modules themselves.
"""

from granflow.cg.kernels import (
                             KERNELS,
                             REGISTRY,
                             SMALL_RZ,
                             Kernel,
                             KernelSpec,
                             kernel_cdf,
                             kernel_cdf2,
                             kernel_dpdf,
                             make_kernel,
)
from granflow.cg.lattice import TABLE_DEGREE, lattice_table
from granflow.cg.sums import (
                             _COMP_AB,
                             N_PARTICLE_FIELDS,
                             N_QUAD_VOLUME,
                             STRESS_COMPONENTS,
                             Grid,
                             cell_momentum_sums,
                             contact_sums,
                             make_grid,
                             particle_field_sums,
                             particle_fields,
                             particle_sums,
                             scratch_buffer,
                             volume_quadrature,
)

__all__ = ["KERNELS", "REGISTRY", "KernelSpec", "N_QUAD_VOLUME", "N_PARTICLE_FIELDS", "STRESS_COMPONENTS", "SMALL_RZ",
           "TABLE_DEGREE", "Grid", "Kernel", "make_kernel", "make_grid", "volume_quadrature", "particle_sums",
           "particle_field_sums", "cell_momentum_sums", "contact_sums", "scratch_buffer", "particle_fields",
           "lattice_table", "kernel_cdf", "kernel_cdf2", "kernel_dpdf", "_COMP_AB"]

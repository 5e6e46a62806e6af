"""Convergence study: what every DEM choice costs and what it changes.

The package: `settings` (the `convergence:` block), `plan` (scenes, members and the files
they are read from, given by the caller), `compare` (errors, noise floor, tolerance,
refined and recommended members), `cost` (atom-steps and benchmark seconds) and `report`
(the tables, plots and `granflow convergence`). What the workflow and the tests use is
re-exported here.

Per *scene* (one flow at one reference parameter point) the study varies one choice at
a time around a reference run and compares every variant with the most refined run of
the same choice:

    choice               parameter             refined direction (the comparison target)
    steps_per_collision  steps_per_collision   max  (smallest dt: least integration error)
    kappa                kappa                 max  (stiffest: closest to rigid glass beads)
    lateral              lx_d (+ ly_d)         max  (widest: least finite-size effect)
    t_steady             t_steady              max  (longest transient removed before sampling)
    t_sample             t_sample              max  (longest averaging window)
    n_snapshots          n_snapshots           max  (densest sampling of the window)
    cg_width             width_d               min  (narrowest kernel: least smoothing bias,
                                                     w^2 f''/2 for the Gaussian; no new run)

Every direction is the expensive one, so within a choice cost grows toward the refined
end. The CG width is the one choice whose "refined" end is not obviously the truth: a
narrow kernel resolves grain layering and is noisier. The narrowest width tested is the
target because smoothing bias is the error a wider kernel adds; widths below ~0.5 d are
not continuum fields and should not be listed.

Errors (all on the refined run's z grid, restricted to the bulk: the extent is the grid
points where phi >= `phi_frac` max(phi) (`peak_fraction_extent`), and `wall_d` diameters are left out next to each wall
or surface; the variant is interpolated linearly onto that grid and the points outside
its own bulk are dropped too):

    rel_l2_<f> = ||f_variant - f_refined|| / ||f_refined||      f in vx, phi, mu, I
    rel_err_<q> = |q_variant - q_refined| / |q_refined|         q in mu_s, mu_2, I_0

with (mu_s, mu_2, I_0) from granflow.closure.baselines.fit_mu_I on the bulk points of each run.
A fit is *ill-posed*, and its parameters NaN, when the bulk has fewer than 4 points with
I > 0, when I spans less than a factor `min_I_span` (uniform flows such as plane Couette
or a steady chute sit at one point of the mu(I) curve: three parameters cannot be read
from one point), when curve_fit fails, when a parameter ends on a bound, or when a
parameter's 1-sigma error exceeds `max_rel_sigma` of its value. `fit_status` says which.

Noise floor: the same errors between replicate seeds of the reference run, averaged
over ordered pairs (a, b), a != b. A variant is *within tolerance* when, for every
metric in `metrics` that is finite for it, error <= max(noise_factor * noise floor,
tolerance): a difference below the noise cannot be resolved by this study, and
`tolerance` (default 5 %) is accepted when the noise floor is smaller. noise_factor
defaults to 2: the noise floor is a *mean*, and the error of an unbiased variant is
distributed like one replicate pair's, so with a factor of 1 about half of the unbiased
variants would fail; below 2x the mean holds 90 to 97 % of them (a chi distribution with
1 to 3 degrees of freedom). NaN noise floors fall back to the tolerance; NaN errors
(ill-posed fits) are left out of the test. When noise_factor * noise floor exceeds the
tolerance, the reference is *underpowered* and the recommendations say so.

Shared trajectories: LAMMPS on one rank is deterministic, so runs with the same seed,
dt and box that differ only in t_steady, t_sample or n_snapshots follow the *same*
trajectory and sample different windows or subsets of it. Their differences hold the
effect of the choice without the seed noise (common random numbers), which makes the
noise-floor test lenient by about one replicate variance. Runs that change dt, kn or the
box diverge chaotically and are independent realisations. The CG-width variants
coarse-grain the very same particles, so their error is pure smoothing bias.

Cost: wall and CPU seconds from the Snakemake benchmark files of simulate, parse and
coarse_grain (the CG-width variants: the reference's simulate and parse plus their own
coarse-graining), and atom-steps (case.yaml derived.atom_steps, deterministic). The
conventional setting is the reference scene with kn = 2e5 m g / d (Silbert et al. 2001;
m the small-grain mass, g = 9.81 m/s^2 as the unit even without gravity) and
dt = t_c/50; its atom-steps come from granflow.config.sweep.derive, and

    speedup_vs_conventional      = atom_steps(conventional) / atom_steps(variant)
    speedup_wall_vs_conventional = wall(conventional, estimated) / wall(variant)

where the conventional wall is its atom-steps at the reference replicates' measured
simulate throughput plus the reference's measured parse + CG wall.

Recommendation, per scene and choice: walking from the refined end toward the cheap end,
the last variant before the first one outside tolerance (`monotone: true`, the default:
a cheap variant that passes by luck after a more refined one failed is not trusted), or
the cheapest variant within tolerance (`monotone: false`). The combined setting applies
every simulation choice's recommendation to the reference scene at once; its cost is
computed, not measured, and the combination itself has not been run by this study.
"""

from granflow.cg.profilemath import interp_finite
from granflow.convergence.compare import (
                                          bulk_range,
                                          cheap_order,
                                          compare,
                                          comparison_mask,
                                          diameter_of,
                                          fit_bulk,
                                          fit_errors,
                                          noise_floor,
                                          peak_fraction_extent,
                                          pick_refined,
                                          profile_errors,
                                          recommend,
                                          rel_err,
                                          rel_l2,
                                          threshold,
                                          trimmed_bulk_mask,
                                          within_tolerance,
)
from granflow.convergence.cost import (
                                          atom_steps_of,
                                          conventional_atom_steps,
                                          conventional_parameters,
                                          member_cost,
                                          read_benchmark,
)
from granflow.convergence.plan import STAGES, Files, plan, plan_inputs, width_tag
from granflow.convergence.report import (
                                          build_table,
                                          plot_pareto,
                                          plot_scene_profiles,
                                          recommendations,
                                          recommendations_markdown,
                                          report_paths,
                                          underpowered,
                                          write_csv,
                                          write_reports,
)
from granflow.convergence.settings import (
                                          CHOICES,
                                          DEFAULT_SETTINGS,
                                          ERROR_COLUMNS,
                                          FIT_PARAMS,
                                          METRIC_COLUMN,
                                          PROFILE_FIELDS,
                                          REFINED,
                                          SIMULATION_PARAMETERS,
                                          ConvergenceError,
                                          settings_of,
)

__all__ = [
    "CHOICES", "DEFAULT_SETTINGS", "ERROR_COLUMNS", "FIT_PARAMS", "METRIC_COLUMN", "PROFILE_FIELDS",
    "REFINED", "SIMULATION_PARAMETERS", "STAGES", "ConvergenceError", "Files", "atom_steps_of",
    "build_table", "bulk_range", "cheap_order", "compare", "comparison_mask",
    "conventional_atom_steps", "conventional_parameters", "diameter_of", "fit_bulk", "fit_errors",
    "interp_finite", "member_cost", "noise_floor", "peak_fraction_extent", "pick_refined",
    "plan", "plan_inputs", "plot_pareto", "plot_scene_profiles", "profile_errors", "read_benchmark",
    "recommend", "recommendations", "recommendations_markdown", "rel_err", "rel_l2", "report_paths",
    "settings_of", "threshold", "trimmed_bulk_mask", "underpowered", "width_tag", "within_tolerance",
    "write_csv", "write_reports",
]

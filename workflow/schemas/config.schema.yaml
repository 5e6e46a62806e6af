$schema: "https://json-schema.org/draft/2020-12/schema"
title: granflow sweep configuration
description: >
  A sweep is a list of named studies. Each study names a flow, its base parameters and the
  parameters it varies (cartesian product, optional replicate seeds). All parameters are SI.
  Defaults are filled in by granflow.sweep (see `parameters` below for each default).
type: object
additionalProperties: false
required: [studies]
properties:
  results:
    type: string
    default: results
    description: folder that receives every output
  max_particles:
    type: integer
    minimum: 1
    default: 200000
    description: largest grain count of a case; a bigger case is refused unless the config raises this
  max_atom_steps:
    type: number
    exclusiveMinimum: 0
    default: 1.0e+10
    description: largest atom-steps (grains x steps) of a case; a bigger case is refused unless the config raises this
  defaults:
    $ref: "#/$defs/parameters"
    description: base parameters shared by every study (a study's `base` wins)
  studies:
    type: array
    minItems: 1
    items:
      type: object
      additionalProperties: false
      required: [name, flow]
      properties:
        name:
          type: string
          pattern: '^[A-Za-z][A-Za-z0-9_-]{0,63}(?!\n)$'
        flow:
          enum: [couette, gravity_shear, chute, bidisperse_shear, vertical_chute]
        base:
          $ref: "#/$defs/parameters"
        vary:
          type: object
          description: parameter -> list of values (cartesian product over all keys)
          propertyNames:
            $ref: "#/$defs/parameter_names"
          additionalProperties:
            type: array
            minItems: 1
            items: {type: [number, string, boolean]}
        seeds:
          type: array
          items: {type: integer, minimum: 1}
          minItems: 1
          default: [1]
          description: "replicate seeds; each seed is one case: integers from 1 to 899995000 (the templates add up to 5000 and LAMMPS' random() takes at most 900000000; granflow.trust), no two alike"
        coarse_grain:
          $ref: "#/$defs/coarse_grain"
  coarse_grain:
    $ref: "#/$defs/coarse_grain"
  dataset:
    type: object
    additionalProperties: false
    properties:
      n_xi: {type: integer, minimum: 4, default: 32}
      wall_layer_d: {type: number, minimum: 0, default: 2.0}
      extent_phi_fraction: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1, default: 0.5, description: "material edge: phi >= this fraction of the bulk phi"}
      I_floor: {type: number, exclusiveMinimum: 0, default: 1.0e-6, description: "log10_I = log10(max(I, I_floor))"}
      arrested_I: {type: number, minimum: 0, default: 1.0e-4, description: "a case whose largest I is below this does not flow: split 'excluded' (0 keeps all)"}
      exclude_unsteady: {type: boolean, default: true, description: "split 'excluded' for a case whose steady test (granflow.stationarity) says unsteady or arrested; false keeps them, warned"}
      seed: {type: integer, default: 0}
      split:
        type: object
        additionalProperties: false
        description: rules that assign whole cases to train / val / test_interp / test_extrap (granflow.dataset)
        properties:
          test_extrap: {enum: [edges, none], default: edges}
          test_interp_fraction: {type: number, minimum: 0, maximum: 1, default: 0.2}
          extrap_fraction: {type: number, minimum: 0, maximum: 1, default: 0.25}
          val_fraction: {type: number, minimum: 0, maximum: 1, default: 0.15}
          min_train_per_study: {type: integer, minimum: 0, default: 2}
          exclude_params: {type: array, items: {type: string}, default: [seed]}
          assign: {type: object, additionalProperties: {enum: [train, val, test_interp, test_extrap, excluded]}, default: {}}
  train:
    type: object
    additionalProperties: false
    description: FNO and baseline settings (granflow.train documents every key)
    properties:
      direction: {enum: [inverse, forward, state, stress, stress_v, stress_ngf, stress_v_ngf], default: inverse, description: "state = inverse; stress, stress_v: the tasks told the stresses; stress_ngf, stress_v_ngf: their NGF-residual hybrids (granflow.closure.config.TASKS)"}
      inputs: {type: [array, "null"], items: {type: string}, minItems: 1, default: null, description: "null: from direction"}
      outputs: {type: [array, "null"], items: {type: string}, minItems: 1, default: null}
      modes: {type: integer, minimum: 1, default: 12}
      width: {type: integer, minimum: 1, default: 32}
      n_layers: {type: integer, minimum: 1, default: 4}
      padding: {type: number, minimum: 0, default: 0.25}
      epochs: {type: integer, minimum: 1, default: 500}
      lr: {type: number, exclusiveMinimum: 0, default: 3.0e-3}
      scheduler: {enum: [cosine, step, none], default: cosine}
      step_size: {type: [integer, "null"], minimum: 1, default: null, description: "step scheduler: epochs // 4 when null"}
      gamma: {type: number, exclusiveMinimum: 0, maximum: 1, default: 0.5}
      batch_size: {type: integer, minimum: 1, default: 8}
      weight_decay: {type: number, minimum: 0, default: 1.0e-4}
      seed: {type: integer, default: 0}
      num_threads: {type: integer, minimum: 1, default: 2}
      select_best: {type: boolean, default: true, description: "keep the epoch with the lowest val loss, when val is not empty"}
      mlp_hidden: {type: array, items: {type: integer, minimum: 1}, default: [64, 64]}
      mlp_epochs: {type: [integer, "null"], minimum: 1, default: null, description: "null: same as epochs"}
      mu_I_fit_min_I: {type: number, minimum: 0, default: 1.0e-3}
      mu_I_fit_flows: {type: [array, "null"], items: {enum: [couette, gravity_shear, chute, bidisperse_shear, vertical_chute]}, default: null}
      mu_I_calib_flows: {type: array, items: {enum: [couette, gravity_shear, chute, bidisperse_shear, vertical_chute]}, default: [couette], description: "baseline (a): the local law calibrated on training cases of these flows (homogeneous shear)"}
      ngf: {type: boolean, default: true, description: "nonlocal granular fluidity baselines (log10_I outputs only)"}
      extra_tasks: {type: array, items: {enum: [stress, stress_v, stress_ngf, stress_v_ngf]}, default: [stress, stress_v, stress_ngf], description: "tasks trained after the main one by granflow train (model_<task>.pt)"}
      loss_min_snr: {type: number, minimum: 0, default: 0.0}
      cv_folds: {oneOf: [{type: integer, enum: [0]}, {type: integer, minimum: 2}, {const: loco}], default: 0}
      cv_grid: {type: object, additionalProperties: {type: array, minItems: 1}, default: {}}
      cv_metric: {enum: [rel_l2, goal], default: rel_l2}
      inference_repeats: {type: integer, minimum: 1, default: 20}
  solve:
    type: object
    additionalProperties: false
    description: "the steady continuum solver's closures fitted on the training split and scored on every case (granflow.solver.pipeline documents every key)"
    properties:
      enabled: {type: boolean, default: true, description: "fit, train and run the solver closures after the dataset (rules solve_fit, solve_train, solve)"}
      lofo_flows: {type: array, items: {enum: [gravity_shear, chute, bidisperse_shear, vertical_chute]}, default: [gravity_shear, chute, bidisperse_shear], description: "flows each left out of one fold (couette stays in every fold: it calibrates the local mu(I))"}
      never_train: {type: array, items: {enum: [couette, gravity_shear, chute, bidisperse_shear, vertical_chute]}, default: [vertical_chute], description: "flows in no fold's training cases: scored from parameters alone with the full fold's closures"}
      maxfev: {type: integer, minimum: 10, default: 400, description: "most training-loss evaluations of each bounded Powell fit (granflow.solver.fit)"}
      epochs: {type: integer, minimum: 1, default: 200, description: "Adam epochs of each learned closure (granflow.solver.learned.train)"}
      lr: {type: number, exclusiveMinimum: 0, default: 3.0e-3}
      width: {type: integer, minimum: 1, default: 8}
      modes: {type: integer, minimum: 1, default: 6}
      n_layers: {type: integer, minimum: 1, default: 2}
      resolve_every: {type: integer, minimum: 1, default: 5, description: "epochs between full solves of the training cases"}
      members: {type: integer, minimum: 1, default: 5, description: "learned closures trained on the full fold, seeds seed .. seed + members - 1 (the ensemble)"}
      lofo_members: {type: integer, minimum: 1, default: 1, description: "learned closures trained on each leave-one-flow-out fold"}
      seed: {type: integer, default: 0}
      interval: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1, default: 0.9, description: "central probability of the ensemble interval (member spread and DEM standard error in quadrature, normal)"}
      n_boot: {type: integer, minimum: 100, default: 2000, description: "bootstrap draws over cases (granflow.closure.evaluation.percentile_bootstrap)"}
      num_threads: {type: integer, minimum: 1, default: 1}
  resolution_study:
    type: boolean
    default: true
    description: also coarse-grain every case on a grid twice as fine, for the FNO resolution test
  convergence:
    type: object
    additionalProperties: false
    required: [flows]
    description: convergence study (granflow.convergence, docs/results/convergence.md); studies and choices are checked by granflow.convergence.plan
    properties:
      tolerance: {type: number, exclusiveMinimum: 0, default: 0.05}
      noise_factor: {type: number, exclusiveMinimum: 0, default: 2.0}
      wall_d: {type: number, minimum: 0, default: 2.0}
      phi_frac: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1, default: 0.5}
      metrics:
        type: array
        minItems: 1
        items: {enum: [vx, phi, mu, I, mu_s, mu_2, I_0]}
      monotone: {type: boolean, default: true}
      min_I_span: {type: number, minimum: 1, default: 3.0}
      max_rel_sigma: {type: number, exclusiveMinimum: 0, default: 0.5}
      min_points: {type: integer, minimum: 1, default: 3}
      pareto_cost: {enum: [atom_steps, cpu_s, wall_s], default: atom_steps}
      conventional:
        type: object
        additionalProperties: false
        properties:
          kn_mgd: {type: number, exclusiveMinimum: 0, default: 200000}
          steps_per_collision: {type: number, minimum: 10, default: 50}
          g: {type: number, exclusiveMinimum: 0, default: 9.81}
      flows:
        type: object
        minProperties: 1
        additionalProperties:
          type: object
          additionalProperties: false
          required: [choices]
          properties:
            reference: {type: string}
            choices:
              type: object
              additionalProperties:
                oneOf:
                  - {type: array, items: {type: string}, minItems: 1}
                  - type: object
                    additionalProperties: false
                    properties:
                      studies: {type: array, items: {type: string}}
                      parameter: {type: string}
                      also: {type: array, items: {type: string}}
                      refined: {enum: [max, min]}
                      widths: {type: array, items: {type: number, exclusiveMinimum: 0}, minItems: 1}
$defs:
  parameter_names:
    enum: [d, rho_p, mu, restitution, kappa, kn, kt_ratio, gamma_t_ratio, steps_per_collision,
           dt, unsafe_allow_large_dt, lx_d, ly_d, h_d, V, P, theta, size_ratio, fraction_large,
           t_prepare, t_steady, t_sample, n_snapshots, ranks, g, roughness, wall_spacing_d, contacts,
           restart_every_s, t_steady_max, polydispersity, v_start, walls]
  coarse_grain:
    type: object
    additionalProperties: false
    properties:
      kernel: {enum: [gaussian, lucy, heaviside], default: gaussian}
      width_d: {type: number, exclusiveMinimum: 0, default: 1.0}
      stress: {enum: [virial, contact], default: virial}
      weighting: {enum: [point, volume], default: point}
      n_blocks: {type: integer, minimum: 2, default: 5}
      lateral_cell_d: {type: [number, array, "null"], exclusiveMinimum: 0, items: {type: number, exclusiveMinimum: 0}, minItems: 2, maxItems: 2, default: null, description: "also T_cell in profiles.nc: the temperature about the mean velocity of lateral cells of about this side, in mean diameters, or [x, y] sides (a non-square small box's own cells) (granflow.profiles); null: not computed"}
  parameters:
    type: object
    additionalProperties: false
    propertyNames:
      $ref: "#/$defs/parameter_names"
    properties:
      d: {type: number, exclusiveMinimum: 0, default: 1.0e-3, description: "diameter of the (small) flowing grains, m"}
      rho_p: {type: number, exclusiveMinimum: 0, default: 2500.0, description: "grain material density, kg/m^3"}
      mu: {type: number, minimum: 0, default: 0.5, description: "contact friction coefficient"}
      restitution: {type: number, exclusiveMinimum: 0, maximum: 1, default: 0.9, description: "normal restitution of the lightest pair; sets gamma_n"}
      kappa: {type: number, exclusiveMinimum: 0, default: 1.0e+4, description: "stiffness number kn/(P_ref d); sets kn unless kn is given"}
      kn: {type: [number, "null"], exclusiveMinimum: 0, default: null, description: "normal stiffness, N/m (overrides kappa)"}
      kt_ratio: {type: number, minimum: 0, default: 0.2857142857142857, description: "kt/kn"}
      gamma_t_ratio: {type: number, minimum: 0, default: 0.5, description: "gamma_t/gamma_n"}
      steps_per_collision: {type: number, exclusiveMinimum: 0, default: 50, description: "t_c/dt (default 50); below 10 is refused"}
      dt: {type: [number, "null"], exclusiveMinimum: 0, default: null, description: "explicit time step, s (overrides steps_per_collision)"}
      unsafe_allow_large_dt: {type: boolean, default: false, description: "skip the dt <= t_c/10 check (stability tests only)"}
      lx_d: {type: number, exclusiveMinimum: 0, default: 10.0, description: "periodic length in x, diameters"}
      ly_d: {type: number, exclusiveMinimum: 0, default: 8.0, description: "periodic length in y, diameters"}
      h_d: {type: number, exclusiveMinimum: 0, default: 12.0, description: "packed bed height, diameters (the vertical chute: its channel width W between the walls)"}
      V: {type: number, exclusiveMinimum: 0, default: 0.1, description: "plate speed in x, m/s (plate flows)"}
      P: {type: number, exclusiveMinimum: 0, default: 200.0, description: "normal stress on the plate, Pa (plate flows); the vertical chute's wall-normal stress, held by its servo wall"}
      theta: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 90, default: 24.0, description: "chute inclination, degrees"}
      v_start: {type: [number, "null"], exclusiveMinimum: 0, default: null, description: "chute: surface speed of the Bagnold profile the bed starts on after prepare, m/s (null: from mu(I) = tan theta on granflow.rheology.CHUTE_START, fitted to the default grains); set it from a measured run for other grains"}
      size_ratio: {type: number, minimum: 1, default: 1.5, description: "d_large/d (bidisperse)"}
      fraction_large: {type: number, minimum: 0, maximum: 1, default: 0.5, description: "number fraction of large grains (bidisperse)"}
      t_prepare: {type: number, exclusiveMinimum: 0, default: 0.05, description: "settling/compaction time, s"}
      t_steady: {type: number, minimum: 0, default: 0.2, description: "time run to steady state before sampling, s"}
      t_sample: {type: number, exclusiveMinimum: 0, default: 0.1, description: "sampling window, s"}
      n_snapshots: {type: integer, minimum: 2, default: 10, description: "snapshots dumped over the sampling window"}
      ranks: {type: integer, minimum: 1, default: 1, description: "MPI ranks for lmp"}
      g: {type: number, exclusiveMinimum: 0, default: 9.81, description: "gravitational acceleration, m/s^2"}
      roughness: {type: number, minimum: 0, maximum: 0.5, default: 0.15, description: "z jitter of wall grains, diameters"}
      wall_spacing_d: {type: number, minimum: 1.0, maximum: 1.2, default: 1.0, description: "plate flows: the least spacing of the square base (and plate) lattice, diameters; each periodic length L holds floor(L / (this d)) wall grains, so the spacing is L / floor(L / (this d)): the default packs them as densely as touching allows"}
      walls: {enum: [lattice, amorphous], default: lattice, description: "plate flows: the base and the plate as square lattices (wall_spacing_d) or as amorphous RSA layers like the chute base (granflow.config.basepack), whose density and disorder do not change with the box"}
      polydispersity: {type: number, minimum: 0, maximum: 0.3, default: 0.0, description: "flowing grains' diameters uniform in d (1 +- this) (monodisperse flows only): breaks the layering a monodisperse bed orders into; d stays the length unit"}
      contacts: {type: boolean, default: false, description: "also dump contacts (implied by the contact stress method)"}
      restart_every_s: {type: [number, "null"], minimum: 0, default: 0.05, description: "simulated time between LAMMPS restart files, s (0 or null: none); a killed simulate resumes from the last"}
      t_steady_max: {type: [number, "null"], exclusiveMinimum: 0, default: null, description: "steady control: lengthen the steady phase by t_sample at a time until the last t_sample of it is steady (granflow.stationarity.assess_phase), at most to this, s (null: t_steady as given)"}

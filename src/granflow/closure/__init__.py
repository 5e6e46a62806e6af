"""The closure models: FNO, baselines, nonlocal granular fluidity, fitting and use.

Modules:
  fno        the 1-D Fourier neural operator (torch)
  baselines  local mu(I), pointwise MLP, mean profile
  ngf        nonlocal granular fluidity, steady and 1-D
  hybrid     an operator that corrects nonlocal granular fluidity
  config     the closure's settings: train keys and defaults, tasks, inputs
  data       closure inputs and targets from dataset.nc
  fit        fitting the operator and the baselines
  cv         cross-validation over the training cases only
  metrics    metrics per split, output and model
  evaluation  zone metrics on chosen cases, percentile bootstrap over cases (the studies')
  io         model.pt, metrics.json, predictions.nc, history.json
  plots      figures of a trained closure
  train      fit the closure and its baselines on dataset.nc (the train stage)
  predict    forward use of a trained closure on profiles (the predict stage)

Import a module itself (`from granflow.closure import fno`); the package imports none of them,
so that importing one does not load the others."""

__all__ = ["fno", "baselines", "ngf", "hybrid", "config", "data", "fit", "cv", "metrics", "evaluation", "io", "plots",
           "train", "predict"]

"""A steady 1-D continuum solver for the granflow flows, from what a continuum user knows.

`solve(case, closure)` takes a case (a granflow.config.case.Case, from case.yaml or a
config's cases, or a FlowSpec) and a closure (granflow.solver.closures: local mu(I), NGF,
or anything implementing the `Closure` protocol, such as granflow.solver.learned) and
returns the steady profiles as a CF Dataset (granflow.solver.output). The momentum balance
and the phi iteration are granflow.solver.core's; fitting the closures on training cases
is granflow.solver.fit's; scoring against a DEM profile granflow.solver.evaluate's; the
workflow's stages (fit per fold, train the learned ensemble, solve every case) are
granflow.solver.pipeline's.
"""

from __future__ import annotations

from granflow.solver.closures import (
    Closure,
    LocalClosure,
    NGFClosure,
    PhiLaw,
    WallLaw,
    from_params,
)
from granflow.solver.core import NoSteadySolution, solve_profile
from granflow.solver.output import to_dataset, write
from granflow.solver.spec import FlowSpec

__all__ = [
    "Closure",
    "FlowSpec",
    "LocalClosure",
    "NGFClosure",
    "NoSteadySolution",
    "PhiLaw",
    "WallLaw",
    "from_params",
    "solve",
    "solve_profile",
    "to_dataset",
    "write",
]


def solve(case, closure, **kw):
    """Steady profiles of ``case`` with ``closure`` as an xarray.Dataset (granflow.solver.core;
    keywords: dz_d, tol, max_iter)."""
    spec = case if isinstance(case, FlowSpec) else FlowSpec.from_case(case)
    return to_dataset(spec, closure, solve_profile(spec, closure, **kw))

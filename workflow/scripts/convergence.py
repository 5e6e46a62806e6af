"""Convergence reports: speed_vs_error.csv, recommendations, pareto.png (granflow.convergence)."""
from granflow import convergence
from granflow.cli import run_logged


def _report():
    out = snakemake.output
    convergence.write_reports(snakemake.params.plan, {
        "table": out.table,
        "recommendations": out.recommendations,
        "recommendations_md": out.recommendations_md,
        "pareto": out.pareto,
        "profiles": dict(snakemake.params.profile_plots),
    })
    return 0


run_logged(snakemake.log[0], _report)

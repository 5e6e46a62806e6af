"""results/index.html: the one page a person opens first (rule index, `python -m granflow.cli.page`).

It links every case's figures (profiles.png, thermo.png) and files (profiles.nc,
case.yaml, run.yaml, thermo.parquet), the closure's figures and files (model/), and the
physics-check table, the convergence study's figures when there are any, the steady
solver's per-flow table (solve/solve_metrics.json: DEM against the solver's local, NGF and
learned closures from parameters alone) with each case's solver figure beside its DEM
figures, with a short legend of which file is what. Links are relative to
the results folder, so the folder can be moved or zipped. Only files that exist when the
page is written are shown; a figure that the browser cannot decode is marked on the page
(its frame turns red and the banner at the top counts it), by a small inline script that
also writes `data-images-ok` / `data-images-broken` on <body> (read by tests/test_page.py).
"""

from __future__ import annotations

import html
from pathlib import Path

CASE_FIGURES = {
    "profiles.png": "steady depth profiles: phi, vx (linear and log), p, mu (with mu_s, tan(theta) on chutes), "
                    "I (linear and log); bands are one standard error",
    "thermo.png": "run history: kinetic energy and plate (or mean flow) velocity against time, phases shaded",
}
CASE_FILES = {
    "profiles.nc": "the profiles as CF-1.11 NetCDF (ncdump -h, xarray)",
    "case.yaml": "the resolved parameters of the case",
    "run.yaml": "wall time, cost, KE drift, integration check",
    "thermo.parquet": "the thermo table behind thermo.png",
}
CLOSURE_FIGURES = {
    "model/parity.png": "predicted against DEM log10 I per model, creeping zone (I < 1e-3) shaded",
    "model/predictions.png": "predicted against DEM profiles of the test cases",
    "model/mu_I.png": "mu against I of every case and depth, the local mu(I) fit and Jop et al. (2006)",
    "model/training.png": "FNO and MLP loss per epoch",
}
CLOSURE_FILES = {
    "model/metrics.json": "every error figure of the closure and its baselines",
    "model/predictions.nc": "the predictions behind the figures (CF-1.11 NetCDF)",
    "dataset/dataset.nc": "the training dataset, every case on the normalised depth grid",
    "reports/physics_checks.csv": "physics checks of every case (mass, momentum, the flow's own check)",
}
SOLVE_FILES = {
    "solve/solve_metrics.json": "the steady solver from parameters alone: per-flow scores with bootstrap intervals, "
                                "leave-one-flow-out, ensemble coverage, cost",
    "solve/&lt;case&gt;.png": "DEM against the solver's local, NGF and learned closures (vx/U, log10 I, phi)",
    "solve/&lt;case&gt;.nc": "the solver's profiles of the case, one NetCDF group per closure",
    "solve/&lt;case&gt;.comparison.json": "the case's scores per closure",
}
SOLVE_COLUMNS = (("vx_rmse_U", "vx RMSE/U", 3), ("vx_max_U", "vx max/U", 3),
                 ("rmse_log10_I_creeping", "creeping RMSE (dec)", 3),
                 ("rmse_log10_I_creeping_over_noise", "/noise", 1),
                 ("rmse_log10_I_flowing", "flowing RMSE (dec)", 3))
CONVERGENCE_FILES = {
    "reports/pareto.png": "convergence study: error against cost of every DEM and coarse-graining choice",
    "reports/recommendations.md": "convergence study: the recommended setting of each choice",
    "reports/speed_vs_error.csv": "convergence study: the table behind pareto.png",
}

_SCRIPT = """
window.addEventListener("load", function () {
  var ok = 0, broken = [];
  document.querySelectorAll("img").forEach(function (img) {
    if (img.complete && img.naturalWidth > 0 && img.naturalHeight > 0) { ok += 1; }
    else { broken.push(img.getAttribute("src")); img.parentNode.classList.add("broken"); }
  });
  document.body.setAttribute("data-images-ok", String(ok));
  document.body.setAttribute("data-images-broken", String(broken.length));
  var banner = document.getElementById("status");
  banner.textContent = broken.length ? broken.length + " figure(s) could not be shown: " + broken.join(", ")
                                     : ok + " figures shown";
  if (broken.length) { banner.classList.add("bad"); }
});
"""

_STYLE = """
body { font-family: sans-serif; margin: 1.5em; max-width: 1400px; color: #222; }
h1 { margin-bottom: 0.2em; } h2 { border-bottom: 1px solid #ccc; margin-top: 1.6em; }
table.legend td { padding: 0.15em 0.8em 0.15em 0; vertical-align: top; }
figure { display: inline-block; margin: 0.5em 1em 0.5em 0; border: 2px solid transparent; }
figure.broken { border-color: #c00; }
figure img { max-width: 100%; height: auto; display: block; }
figcaption { font-size: 0.85em; color: #555; }
#status { padding: 0.3em 0.6em; background: #e8f4e8; display: inline-block; }
#status.bad { background: #f8d7d7; }
nav a { margin-right: 0.8em; }
"""


def _link(rel: str, text: str | None = None) -> str:
    return f'<a href="{html.escape(rel, quote=True)}">{html.escape(text or rel)}</a>'


def _figure(rel: str, caption: str) -> str:
    src = html.escape(rel, quote=True)
    return (f'<figure><a href="{src}"><img src="{src}" alt="{html.escape(rel, quote=True)}"></a>'
            f"<figcaption>{html.escape(rel)}: {html.escape(caption)}</figcaption></figure>")


def _anchor(case: str) -> str:
    return "case-" + "".join(c if c.isalnum() else "-" for c in case)


def build(results: str | Path, cases: list[str], title: str = "granflow results") -> str:
    """The page's HTML for the results folder `results` and its cases (names below runs/)."""
    root = Path(results)
    have = lambda rel: (root / rel).is_file()
    out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
           f"<title>{html.escape(title)}</title><style>{_STYLE}</style></head><body>",
           f"<h1>{html.escape(title)}</h1>", '<p id="status">checking figures…</p>']
    out.append("<h2>Which file is what</h2><table class=\"legend\">")
    for rel, what in {**{f"runs/&lt;case&gt;/{k}": v for k, v in {**CASE_FIGURES, **CASE_FILES}.items()},
                      **CLOSURE_FIGURES, **CLOSURE_FILES, **SOLVE_FILES, **CONVERGENCE_FILES}.items():
        out.append(f"<tr><td><code>{rel}</code></td><td>{html.escape(what)}</td></tr>")
    out.append("</table>")
    closure = [r for r in {**CLOSURE_FIGURES, **CLOSURE_FILES} if have(r)]
    if closure:
        out.append("<h2 id=\"closure\">Closure</h2><p>")
        out.append(" · ".join(_link(r) for r in CLOSURE_FILES if have(r)) + "</p>")
        out += [_figure(r, c) for r, c in CLOSURE_FIGURES.items() if have(r)]
    if have("solve/solve_metrics.json"):
        out += _solver_tables(root / "solve" / "solve_metrics.json")
    conv = sorted(root.glob("reports/convergence_*.png"))
    if have("reports/pareto.png") or conv:
        out.append("<h2 id=\"convergence\">Convergence study</h2><p>")
        out.append(" · ".join(_link(r) for r in CONVERGENCE_FILES if have(r)) + "</p>")
        if have("reports/pareto.png"):
            out.append(_figure("reports/pareto.png", CONVERGENCE_FILES["reports/pareto.png"]))
        out += [_figure(str(p.relative_to(root)), "a scene's profiles at every setting against its reference")
                for p in conv]
    out.append(f"<h2 id=\"cases\">Cases ({len(cases)})</h2><nav>")
    out.append(" ".join(_link(f"#{_anchor(c)}", c) for c in cases) + "</nav>")
    for case in cases:
        base = f"runs/{case}"
        out.append(f'<h3 id="{_anchor(case)}">{html.escape(case)}</h3><p>')
        out.append(" · ".join(_link(f"{base}/{f}", f) for f in CASE_FILES if have(f"{base}/{f}")) + "</p>")
        out += [_figure(f"{base}/{f}", c) for f, c in CASE_FIGURES.items() if have(f"{base}/{f}")]
        if have(f"solve/{case}.png"):
            out.append(_figure(f"solve/{case}.png", SOLVE_FILES["solve/&lt;case&gt;.png"]))
    out.append(f"<script>{_SCRIPT}</script></body></html>")
    return "\n".join(out) + "\n"


def _cell(v, digits: int) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def _solver_tables(path: Path) -> list[str]:
    """The per-flow tables of solve_metrics.json (held-out and leave-one-flow-out cases),
    with the 95 % bootstrap interval of each RMSE beside it, and the ensemble coverage."""
    import json

    doc = json.loads(path.read_text())
    out = ['<h2 id="solver">Steady solver from parameters alone</h2><p>',
           _link("solve/solve_metrics.json") + ": every flow's cases solved from their case.yaml, "
           "closures fitted on training cases only; figures per case below, beside the DEM's.</p>"]
    for group, what in (("held_out", "held-out cases"), ("lofo", "leave one flow out")):
        tab = doc["per_flow"].get(group) or {}
        if not tab:
            continue
        out.append(f"<h3>{html.escape(what)}</h3><table class=\"legend\"><tr><th>flow</th>"
                   "<th>closure</th><th>cases</th>"
                   + "".join(f"<th>{html.escape(h)}</th>" for _, h, _ in SOLVE_COLUMNS) + "</tr>")
        for flow, by in tab.items():
            for cl, r in by.items():
                cells = []
                for key, _, digits in SOLVE_COLUMNS:
                    ci = (r.get("ci95") or {}).get(key)
                    cells.append(_cell(r.get(key), digits)
                                 + (f" [{ci[0]:.{digits}f}, {ci[1]:.{digits}f}]" if ci else ""))
                out.append(f"<tr><td>{html.escape(flow)}</td><td>{html.escape(cl)}</td>"
                           f"<td>{r.get('n_cases', 0)}</td>"
                           + "".join(f"<td>{html.escape(c)}</td>" for c in cells) + "</tr>")
        out.append("</table>")
    ens = doc.get("ensemble") or {}
    rows = [(g, f, c) for g in ("held_out", "lofo") for f, c in (ens.get(g) or {}).items()]
    if rows:
        out.append(f"<h3>Ensemble interval ({100 * ens['interval']:.0f} %) coverage of DEM points</h3>"
                   "<table class=\"legend\"><tr><th>cases</th><th>flow</th><th>vx</th><th>log10 I</th></tr>")
        for g, f, c in rows:
            out.append(f"<tr><td>{g}</td><td>{html.escape(f)}</td><td>{_cell(c['vx']['coverage'], 2)}</td>"
                       f"<td>{_cell(c['log10_I']['coverage'], 2)}</td></tr>")
        out.append("</table>")
    return out


def write(results: str | Path, cases: list[str], path: str | Path | None = None) -> Path:
    """Write the page (default results/index.html) atomically; returns its path."""
    from granflow.atomic import write_text

    target = Path(path) if path else Path(results) / "index.html"
    return write_text(target, build(results, cases))

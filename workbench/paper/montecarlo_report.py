"""The reproduction report's Monte Carlo and numerics tables: the Monte Carlo metrics with their
discretisation error, the observed order per reported run, the failed runs and the filter-gain sweep."""

from __future__ import annotations

import numpy as np

from workbench.analysis.comparison import LABELS
from workbench.analysis.metrics import DISPLAY_UNIT
from workbench.document import Table
from workbench.model.plant import TRACKED
from workbench.paper.reproduction import Reproduction
from workbench.reports.tables import format_measured

CH = ("z", "φ", "θ", "ψ")  # the tracked channels as the paper's tables name them


def unit_head() -> tuple[str, ...]:
    """The channel columns of a table: ``("z (m)", "φ (deg)", ...)``."""
    return tuple(f"{s} ({DISPLAY_UNIT[c]})" for s, c in zip(CH, TRACKED))


def montecarlo_table(rep: Reproduction) -> Table:
    rows = []
    for label, mc in rep.montecarlo.items():
        s = mc.summary()
        disc = rep.montecarlo_discretisation.get(label)
        for metric in ("rmse", "mae"):
            cells = []
            for c in TRACKED:
                e = None if disc is None else disc.error[f"{metric}.{c}"]
                mean, _, err = format_measured(s[metric][c]["mean"], e).partition(" ± ")
                places = len(mean.split(".")[1]) if "." in mean else 0
                cells.append(
                    f"{mean} ± {s[metric][c]['std']:.{places}f} ({s[metric][c]['worst']:.{places}f})" + (f" [dt: ±{err}]" if err else "")
                )
            rows.append((label, metric.upper()) + tuple(cells))
    return Table(
        ("gain set", "index") + unit_head(),
        tuple(rows),
        caption="Monte Carlo (68)-(69): mean ± std (worst) over the runs that did not fail; [dt: ± e] the "
        "discretisation error, estimated on a few representative runs (see 'Discretisation error')",
    )


def discretisation_table(rep: Reproduction) -> Table:
    """Observed order and error per reported run: the evidence behind the digits of the tables."""
    rows = []
    cases = [(gs.label, LABELS[k], e) for gs in rep.gain_sets for k, e in gs.discretisation.items()]
    cases += [(label, "Monte Carlo (representative runs)", e) for label, e in rep.montecarlo_discretisation.items()]
    for label, who, e in cases:
        q = e.observed_order
        for metric in ("mae", "rmse"):
            rows.append(
                (label, who, metric.upper(), "n/a" if q is None else f"{q:.2f}") + tuple(f"{e.error[f'{metric}.{c}']:.1e}" for c in TRACKED)
            )
    return Table(
        ("gain set", "run", "index", "observed order") + unit_head(),
        tuple(rows),
        caption="Discretisation error of the reported values at dt (Richardson from dt, dt/2, dt/4 with the observed order)",
    )


DISCRETISATION_NOTE = (
    "The metrics converge at first order in dt, not RK4's fourth. Measured (workbench bench, row 'discretisation'): "
    "the RK4 step has order 4 on a smooth loop; the first order comes mostly from the metric itself, Table 1's mean "
    "over the N+1 grid points, whose end points carry a quadrature error dt/T ((f(0) + f(T))/2 - mean f) that is "
    "large here because the run starts tilted. A trapezoid-rule average removes that term (the angles' differences "
    "drop about a hundredfold); what remains is the irregular error of the sign and |x|^b terms. Table 1 keeps the "
    "grid mean, so its numbers do not change; the digits printed above are those the error supports."
)


def failed_table(rep: Reproduction) -> Table:
    rows = tuple(
        (label, str(f["run"]), str(f["run_seed"]), f["failure"]["reason"], f"{f['failure']['time']:.3f}")
        for label, mc in rep.montecarlo.items()
        for f in mc.failed
    )
    return Table(
        ("gain set", "run", "run seed (--run-seed)", "reason", "t (s)"),
        rows or (("-", "-", "-", "none", "-"),),
        caption="Failed Monte Carlo runs",
    )


def sweep_table(rep: Reproduction) -> Table:
    sw = rep.sweep
    if sw is None:
        raise ValueError("no filter sweep in this reproduction")
    rows = tuple(
        (f"{l2:.3g}",) + tuple("diverged" if not np.isfinite(v) else f"{v:.3g}" for v in row) for l2, row in zip(sw.lambda2, sw.residual)
    )
    return Table(
        ("λ2 \\ λ1",) + tuple(f"{x:.3g}" for x in sw.lambda1),
        rows,
        caption="max |e_z| (m) over the last third of the run, printed gains otherwise",
    )

"""``workbench gains``: the declared entries of ``p`` with units, rules and sources."""

from __future__ import annotations

import argparse

from workbench.control.registry import available
from workbench.document import text_table
from workbench.errors import InputError
from workbench.model.parameters import ParameterLayout, suggest
from workbench.model.plant import PLANT_SPECS


class Gains:
    name = "gains"
    help = "list every gain and plant parameter: default, unit, admissible range, paper source"

    def add_arguments(self, parser: argparse.ArgumentParser) -> None:
        parser.add_argument("--kind", default="ntsm-dsc", help="controller kind: a built-in (ntsm-dsc, ftdsc) or an installed plug-in")
        parser.add_argument("--markdown", action="store_true", help="print a Markdown table")

    def run(self, args: argparse.Namespace) -> int:
        controllers = available()
        if args.kind not in controllers:
            raise InputError(
                f"--kind {args.kind}: unknown controller{suggest(args.kind, tuple(controllers))}; allowed: {', '.join(sorted(controllers))}"
            )
        ctrl = controllers[args.kind]()
        layout = ParameterLayout(ctrl.gain_specs + PLANT_SPECS, ctrl.conditions)
        rows = [("name", "default", "unit", "rule", "source")]
        for s in layout.specs:
            default = "[" + ", ".join(f"{v:g}" for v in s.default) + "]" if isinstance(s.default, tuple) else f"{s.default:g}"
            rows.append((s.name + ("[axis]" if s.per_axis else ""), default, s.unit, s.interval.describe(s.name), s.source))
        for c in layout.conditions:
            rows.append(("+".join(c.names), "", "", c.rule + (" per axis" if c.per_axis else ""), c.source))
        if args.markdown:
            print("| " + " | ".join(rows[0]) + " |")
            print("|" + "---|" * len(rows[0]))
            for r in rows[1:]:
                print("| " + " | ".join(r) + " |")
        else:
            for line in text_table(rows[0], rows[1:], left=range(len(rows[0]))).split("\n"):
                print(line.rstrip())
        return 0

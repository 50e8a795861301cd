"""``twiplab design EXPERIMENT.yaml``: the SMC design of Section 3 as a report or JSON."""

from __future__ import annotations

import argparse
import json

import numpy as np

from twiplab.commands import add_set_option
from twiplab.config import load_experiment
from twiplab.control.factory import lqr_gain_for, smc_design_for
from twiplab.design import SmcDesign


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser("design", help="print the controller design (paper eqs. 7-40) for an experiment")
    p.add_argument("experiment", help="experiment YAML file")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the report")
    p.add_argument(
        "--emit-c",
        metavar="DIR",
        help="write the design as single-precision C for the firmware (twip_design.h/.c) into DIR",
    )
    add_set_option(p)
    return p


def _mat(a: np.ndarray, indent: str = "    ") -> str:
    a = np.atleast_2d(a)
    return "\n".join(indent + "  ".join(f"{v:>11.4f}" for v in row) for row in a)


def report(d: SmcDesign, exp_name: str, lqr_k: np.ndarray | None) -> str:
    c = d.coefficients
    out = [
        f"SMC design for {exp_name}",
        "",
        f"n1..n4 (eq. 2): {c.n1:.6g}, {c.n2:.6g}, {c.n3:.6g}, {c.n4:.6g}",
        "A (eq. 7):",
        _mat(d.lin.A),
        f"B (eq. 7):    {'  '.join(f'{v:.4f}' for v in d.lin.B)}",
        f"f_u2 (eq. 8): {'  '.join(f'{v:.4f}' for v in d.lin.f_u2)}   (norm {d.lin.f_u2_norm:.4f})",
        "Assumption 1 (controllability): holds",
        f"Θ (eq. 13) = {d.Theta:.4f}",
        "Ā (eq. 15):",
        _mat(d.A_bar),
        f"B̄ (eq. 15):   {'  '.join(f'{v:.4f}' for v in d.B_bar)}   (B2 = {d.B2:.4f})",
        f"δ = ({', '.join(f'{v:g}' for v in d.delta)})  —  Lemma 1 (22): "
        + ("holds" if d.lemma1.holds else "violated: " + "; ".join(d.lemma1.violated())),
        "Ā11^s (eq. 21):",
        _mat(d.A11s),
        "  eigenvalues: "
        + ", ".join(f"{z.real:.4f}{z.imag:+.4f}j" for z in d.A11s_eigenvalues)
        + ("  (Hurwitz)" if d.hurwitz else "  (NOT Hurwitz)"),
        "P (eq. 25, Q as given):",
        _mat(d.P),
        "Control law (28) / (40):",
        f"  u = {d.scale:.7f} {{ {d.k_omega2:.4f} ω2 + {d.k_omega3:.4f} ω3 + {d.k_omega4:.4f} ω4",
        f"        + [ {abs(d.B2):.4f} β + {d.switching_gain_factor:.1f} (γ + ‖A‖‖x_d‖ + ‖ẋ_d‖) + ρ ] s(σ) }}",
        f"  σ = {d.delta[0]:g} ω1 + {d.delta[1]:g} ω2 + {d.delta[2]:g} ω3 + ω4,   ‖A‖ = {d.A_norm:.4f}",
    ]
    if lqr_k is not None:
        out.append("LQR baseline gain K (u = −K x): " + "  ".join(f"{k:.4f}" for k in lqr_k))
    return "\n".join(out)


def run(args: argparse.Namespace) -> int:
    exp = load_experiment(args.experiment, args.overrides)
    if args.emit_c:
        from pathlib import Path

        from twiplab.emit_c import emit_design

        emitted = emit_design(exp, Path(args.emit_c))
        print(
            f"design: wrote {emitted.header} and {emitted.source} "
            f"(experiment {exp.name}, hash 0x{emitted.experiment_hash:08x})"
        )
        return 0
    d = smc_design_for(exp)
    k = lqr_gain_for(exp)
    if args.json:
        data = d.to_json()
        data["experiment"] = exp.name
        data["lqr_K"] = k.tolist()
        print(json.dumps(data, indent=2))
    else:
        print(report(d, exp.name, k))
    return 0

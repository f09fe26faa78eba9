"""Paper-mode gamma over tau1 on the default model, with the independent certificates of each point.

Run: python benchmarks/paper_gamma_sweep.py   (science, not speed: it prints the README's table)
"""

from __future__ import annotations

import math

import numpy as np

from heli_lmi_ros.pipeline import build_design, run_synthesis
from heli_lmi_ros.settings import validate


def main() -> None:
    """Print the README table: paper-mode gamma over tau1, with each point's independent certificates."""
    print(
        "| tau1 | status | gamma (SDP) | sqrt(gamma^2 + tau2 lmax(R)) | ||T_rz||inf | eq. 24 bound max|u_i| | "
        "step-set max|u_i| | E(P) invariant |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for tau1 in (0.05, 0.1, 0.5, 1.0, 2.0, 5.0, 8.0, 10.0, 12.0, 14.0):
        design = build_design(validate({"mode": "paper", "tau1": tau1}))
        g, c = run_synthesis(design, arbitrary_references=False)
        if not g.ok:
            print(f"| {tau1:g} | {g.status} | - | - | - | - | - | - |")
            continue
        loose = math.sqrt(g.gamma**2 + g.tau2 * np.linalg.eigvalsh(design.R).max())
        print(
            f"| {tau1:g} | {g.status} | {g.gamma:.4f} | {loose:.4f} | {c['hinf_norm']:.4f} | "
            f"{max(c['ellipsoid_bound']):.3f} | {max(c['step_set_bound']):.3f} | {c['ellipsoid_invariant']} |"
        )


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""Reference values for nxtbal's classical designs, computed with python-control and SciPy.

The plant is the seed's simplebalance_env.m model, rebuilt here from its physical constants:
    A = [0 1; m g l / (2 m l^2) 0],  B = [0; M l / (2 m l^2)]
Run:  pip install control scipy && python3 data/reference/make_design_reference.py
It rewrites data/reference/design_reference.json beside this script.
"""
import json
import pathlib

import control
import numpy as np
import scipy
import scipy.linalg

g, l, m, M = 9.81, 0.11125, 652.039032, 28.3495231
A = np.array([[0.0, 1.0], [m * g * l / (2 * m * l**2), 0.0]])
B = np.array([[0.0], [M * l / (2 * m * l**2)]])

lqr_cases = []
for q, r in [([1.0, 0.01], 1e-6), ([1.0, 0.0], 1.0), ([100.0, 1.0], 1e-4), ([1.0, 1.0], 1e-8)]:
    K, S, E = control.lqr(A, B, np.diag(q), np.array([[r]]))
    P = scipy.linalg.solve_continuous_are(A, B, np.diag(q), np.array([[r]]))
    lqr_cases.append({
        "q": q, "r": r,
        "gains": K.ravel().tolist(),
        "riccati": P.ravel().tolist(),          # row by row
        "closed_loop_poles": [[e.real, e.imag] for e in E],
    })

place_cases = []
for poles in [[-10.0, -12.0], [-61.5 + 6.0j, -61.5 - 6.0j], [-3.0, -40.0]]:
    K = control.acker(A, B, poles)
    K2 = control.place(A, B, poles) if len({p for p in poles}) == len(poles) else K
    place_cases.append({
        "poles": [[complex(p).real, complex(p).imag] for p in poles],
        "gains_acker": np.asarray(K).ravel().tolist(),
        "gains_place": np.asarray(K2).ravel().tolist(),
    })

# Unsaturated closed-loop response x(t) = expm((A - B K) t) x0 at a few times.
K = np.array([[1000.0, 100.0]])
x0 = np.array([0.1, 0.0])
expm_case = {
    "gains": K.ravel().tolist(), "x0": x0.tolist(),
    "samples": [[t, *(scipy.linalg.expm((A - B @ K) * t) @ x0).tolist()] for t in [0.0, 0.1, 0.5, 1.0, 2.0]],
}

out = {
    "generated_by": "data/reference/make_design_reference.py",
    "tools": {"python-control": control.__version__, "scipy": scipy.__version__, "numpy": np.__version__},
    "a21": A[1, 0], "b2": B[1, 0],
    "lqr": lqr_cases, "place": place_cases, "expm": expm_case,
}
path = pathlib.Path(__file__).with_name("design_reference.json")
path.write_text(json.dumps(out, indent=2) + "\n")
print(f"wrote {path}")

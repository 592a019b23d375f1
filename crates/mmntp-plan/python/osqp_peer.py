"""Solve a QP exported by mmntp-plan (`QpData` as JSON) with OSQP, as an independent peer.

Usage: python3 osqp_peer.py QP.json  ->  prints {"objective": .., "solve_time_ms": .., "status": ..}
The QP is  min 1/2 z'Pz + q'z + constant  s.t.  A[:n_eq] z = b[:n_eq],  A[n_eq:] z <= b[n_eq:],
with P given as its upper triangle.
"""
import json
import sys
import time

import numpy as np
import osqp
import scipy.sparse as sp


def main(path):
    with open(path) as f:
        qp = json.load(f)
    n, n_eq, n_ineq = qp["n"], qp["n_eq"], qp["n_ineq"]
    m = n_eq + n_ineq
    pt = np.array(qp["p_triplets"], dtype=float).reshape(-1, 3)
    at = np.array(qp["a_triplets"], dtype=float).reshape(-1, 3)
    p = sp.csc_matrix((pt[:, 2], (pt[:, 0].astype(int), pt[:, 1].astype(int))), shape=(n, n))
    a = sp.csc_matrix((at[:, 2], (at[:, 0].astype(int), at[:, 1].astype(int))), shape=(m, n))
    q = np.array(qp["q"], dtype=float)
    b = np.array(qp["b"], dtype=float)
    lower = np.concatenate([b[:n_eq], np.full(n_ineq, -np.inf)])
    solver = osqp.OSQP()
    solver.setup(p, q, a, lower, b, verbose=False, eps_abs=1e-8, eps_rel=1e-8,
                 max_iter=50000, polishing=True, polish_refine_iter=10)
    t = time.perf_counter()
    res = solver.solve()
    ms = (time.perf_counter() - t) * 1e3
    z = res.x
    full = p + sp.triu(p, 1).T
    obj = 0.5 * z @ (full @ z) + q @ z + qp["constant"]
    print(json.dumps({"objective": float(obj), "solve_time_ms": ms,
                      "status": str(res.info.status), "iterations": int(res.info.iter)}))


if __name__ == "__main__":
    main(sys.argv[1])

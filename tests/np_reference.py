"""Independent numpy references shared by the tests: occupancies by a forward pass, optimal returns by
enumerating every deterministic policy, and a CSV writer for hand-made input files."""

import csv
import itertools

import numpy as np


def np_occupancy(P, mu, pi):
    """d[h, s, a] by a forward pass (numpy): P (H, S, A, S), mu (S,), pi (H, S, A)."""
    H, S, A, _ = P.shape
    d = np.zeros((H, S, A))
    rho = mu.copy()
    for h in range(H):
        d[h] = rho[:, None] * pi[h]
        rho = np.einsum("sa,sat->t", d[h], P[h])
    return d


def brute_optimal_return(P, mu, r):
    """max over all A^(H S) deterministic policies of <d^pi, r> (numpy enumeration)."""
    H, S, A, _ = P.shape
    return max(float((np_occupancy(P, mu, np.eye(A)[np.array(c).reshape(H, S)]) * r).sum())
               for c in itertools.product(range(A), repeat=H * S))


def write_csv(path, header, rows):
    """A CSV file with ``header`` and ``rows``; returns ``path``."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
    return path

# SPDX-License-Identifier: GPL-3.0-or-later
"""A check of the fix proposed for isotropic_fit's feature springs (README, "Faults found by a soak
run"): the distance d between the lines of two opposite edges, against the material line along their
rest common perpendicular n0, q = d0 |F n0| (F the tet's deformation gradient), in numpy alone.

Prints (2026-12-25): the first variations at rest agree to 1.1e-8 (finite differences) over 200 random
tets x 3 edge pairs, so the linear response and the fit would stay; at the flattened tet of
tests/python/test_known_faults.py the gradient of d is 3.16, 39 and 399 times its rest size as the
edges turn parallel (eps 0.1, 0.01, 0.001), that of q 1 time.

Usage: python tests/soak/feature_material_line.py   (a second)
"""
import numpy as np
rng = np.random.default_rng(1)
def dist(x, q):  # distance between lines (x[q0],x[q1]) and (x[q2],x[q3]), signed along a x b
    a = x[q[1]] - x[q[0]]; b = x[q[3]] - x[q[2]]; c = np.cross(a, b)
    return np.dot(x[q[2]] - x[q[0]], c) / np.linalg.norm(c)
def material(x, X, q):
    Dm = np.stack([X[1]-X[0], X[2]-X[0], X[3]-X[0]], 1); Ds = np.stack([x[1]-x[0], x[2]-x[0], x[3]-x[0]], 1)
    F = Ds @ np.linalg.inv(Dm)
    a = X[q[1]] - X[q[0]]; b = X[q[3]] - X[q[2]]; n0 = np.cross(a, b); n0 /= np.linalg.norm(n0)
    d0 = dist(X, q)
    return d0 * np.linalg.norm(F @ n0)
def grad(f, x, h=1e-7):
    g = np.zeros_like(x)
    for i in range(4):
        for j in range(3):
            e = np.zeros_like(x); e[i, j] = h
            g[i, j] = (f(x + e) - f(x - e)) / (2 * h)
    return g
worst = 0
for trial in range(200):
    X = rng.normal(size=(4, 3))
    for q in ([0, 1, 2, 3], [0, 2, 1, 3], [0, 3, 1, 2]):
        gd = grad(lambda x: dist(x, q), X); gm = grad(lambda x: material(x, X, q), X)
        worst = max(worst, np.abs(gd - gm).max() / np.abs(gd).max())
print("rest: largest relative difference of the first variations over 200 random tets x 3 pairs:", worst)
# a flattened tet: opposite edges 0-2 and 1-3 nearly parallel
L = 0.01
X = np.array([[0, 0, 0], [L, 0, 0], [L / 2, L * np.sqrt(3) / 2, 0], [L / 2, L * np.sqrt(3) / 6, L * np.sqrt(2 / 3)]])
h = 0.6 * L
for eps in (1e-1, 1e-2, 1e-3):
    x = np.array([[0, 0, 0], [0, h, 0.2 * L], [L, 0, 0], [L, h, 0.2 * L - eps * L]])
    q = [0, 2, 1, 3]
    gd = grad(lambda y: dist(y, q), x, 1e-9); gm = grad(lambda y: material(y, X, q), x, 1e-9)
    g0 = grad(lambda y: dist(y, q), X, 1e-9)
    print(f"eps {eps:g}: |grad d| / rest {np.linalg.norm(gd)/np.linalg.norm(g0):.3g}, |grad q_material| / rest {np.linalg.norm(gm)/np.linalg.norm(g0):.3g}")

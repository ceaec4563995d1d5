"""The closed-form Jacobian products of the lead-follower layer agree with the block matrices,
on many random trees, both bearing frames."""

from __future__ import annotations

import numpy as np
import pytest

from cluster.lfkin import (
    lf_blocks,
    lf_jacobian_apply,
    lf_kin,
    lf_local_inverse,
    lf_local_inverse_apply,
)


def random_tree(rng: np.random.Generator, n: int) -> np.ndarray:
    parents = np.full(n, -1)
    for i in range(1, n):
        parents[i] = rng.integers(0, i)
    perm = rng.permutation(n)  # the root need not be index 0
    inv = np.argsort(perm)
    return np.array([-1 if parents[perm[i]] < 0 else inv[parents[perm[i]]] for i in range(n)])


@pytest.mark.parametrize("body", [False, True])
def test_closed_form_products_match_the_blocks(body):
    rng = np.random.default_rng(5)
    for _ in range(200):
        n = int(rng.integers(2, 40))
        parents = random_tree(rng, n)
        poses = np.column_stack([rng.uniform(-9, 9, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
        vels = rng.normal(0, 1, (n, 3))
        lead = np.where(parents < 0, np.arange(n), parents)
        A, B = lf_blocks(poses, parents, body, min_distance=1e-6)
        want = np.einsum("kij,kj->ki", A, vels[lead]) + np.einsum("kij,kj->ki", B, vels)
        np.testing.assert_allclose(lf_jacobian_apply(poses, parents, vels, body), want,
                                   rtol=1e-12, atol=1e-12)
        fol = np.flatnonzero(parents >= 0)
        cb = lf_kin(poses, parents, body)[fol]
        cd = rng.normal(0, 1, (fol.size, 3))
        M, C = lf_local_inverse(cb, poses[parents[fol], 2], body)
        want = (np.einsum("kij,kj->ki", M, vels[parents[fol]])
                + np.einsum("kij,kj->ki", C, cd))
        got = lf_local_inverse_apply(cb, poses[parents[fol], 2], vels[parents[fol]], cd, body)
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)

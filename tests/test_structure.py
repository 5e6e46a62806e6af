"""granflow.analysis.structure against the textbook Steinhardt values of perfect lattices."""
import numpy as np
import pytest

from granflow.analysis import structure


def fcc(n: int, a: float = 1.0) -> np.ndarray:
    cell = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    grid = np.array([[i, j, k] for i in range(n) for j in range(n) for k in range(n)], float)
    return a * (grid[:, None, :] + cell[None, :, :]).reshape(-1, 3)


def test_fcc_and_simple_cubic_give_steinhardts_values():
    """q6 = 0.57452 (fcc, 12 neighbours), 0.35355 (sc, 6); fcc all crystalline, and sc none
    (6 solid bonds, fewer than the 7 the criterion asks for)."""
    a, n = 1.6, 4
    order = structure.bond_order(fcc(n, a), (n * a,) * 3, 0.85 * a)
    assert np.all(order["neighbours"] == 12)
    assert order["q6"] == pytest.approx(0.57452, abs=2e-5)
    assert structure.crystalline(order).all()
    sc = np.array([[i, j, k] for i in range(6) for j in range(6) for k in range(6)], float) * a
    order = structure.bond_order(sc + 0.3, (6 * a,) * 3, 1.2 * a)
    assert np.all(order["neighbours"] == 6)
    assert order["q6"] == pytest.approx(0.35355, abs=2e-5)
    assert not structure.crystalline(order).any()


def test_open_axis_and_bulk_order_of_a_slab():
    """An fcc slab periodic in x, y and open in z: the surfaces lose neighbours, the bulk
    (3 d from each face) is a perfect crystal; a rotated copy in a large open box too."""
    d = 1.0
    a = d * np.sqrt(2.0)                    # nearest neighbours touch
    n = 6
    pos = fcc(n, a)
    flowing = np.ones(len(pos), bool)
    res = structure.bulk_order(pos, (n * a, n * a, None), d, flowing)
    assert res["crystalline_fraction"] == 1.0
    assert res["q6"] == pytest.approx(0.57452, abs=2e-5)
    assert res["neighbours"] == 12.0
    order = structure.bond_order(pos, (n * a, n * a, None), structure.RC_D * d)
    assert order["neighbours"].min() < 12  # the open faces
    c, s = np.cos(0.7), np.sin(0.7)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    turned = pos @ rot.T
    order = structure.bond_order(turned, (None, None, None), structure.RC_D * d)
    inner = np.linalg.norm(turned - turned.mean(axis=0), axis=1) < 2.0 * a
    assert inner.sum() > 20 and np.all(order["neighbours"][inner] == 12)
    assert order["q6"][inner] == pytest.approx(0.57452, abs=2e-5)


def test_a_random_gas_is_not_crystalline():
    rng = np.random.default_rng(3)
    n, box = 4000, 14.0                     # number density 1.46: ~12 neighbours within 1.25
    pos = rng.uniform(0, box, (n, 3))
    order = structure.bond_order(pos, (box,) * 3, 1.25)
    assert 10 < order["neighbours"].mean() < 14
    assert structure.crystalline(order).mean() < 0.01
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        structure.bond_order(pos[:, :2], (box,) * 3, 1.25)

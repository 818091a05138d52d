"""Measurements on hand-built lattices with known outermost sites, kinks and blocked particles."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim.errors import InputError
from sim.lattice import source_x
from sim.measure import (
    DEFAULT_H_OFFSET,
    ROW_HEIGHT,
    kink_density,
    shift_collapse,
    site_x,
    surface,
    surface_table,
)

L = 47  # top row 46 is even: the source column has integer X = 23


def heap_from_edges(size: int, right: np.ndarray, left: np.ndarray, xs: float) -> np.ndarray:
    """Mask whose row j holds every site with -left[j] <= X - xs <= right[j] (rows 0..len-1)."""
    mask = np.zeros((size, size), dtype=bool)
    for j in range(len(right)):
        x = site_x(j, np.arange(size)) - xs
        mask[j] = (x <= right[j] + 1e-12) & (x >= -left[j] - 1e-12)
    return mask


def edges_with_kinks(top: int, kinks: np.ndarray, top_x: float) -> np.ndarray:
    """Right edges of rows 0..top: x(top) = top_x, x(j) = x(j+1) + 1/2 + kinks[j]."""
    x = np.empty(top + 1)
    x[top] = top_x
    for j in range(top - 1, -1, -1):
        x[j] = x[j + 1] + 0.5 + kinks[j]
    return x


def test_site_and_source_positions() -> None:
    assert site_x(0, 3) == 3.0
    assert site_x(1, 3) == 3.5
    assert source_x(512) == 256.5  # top row 511 is odd: shifted by 1/2
    assert source_x(17) == 8.0
    assert source_x(10, source_row=4, source_col=2) == 2.0


def test_perfect_60_degree_heap_has_no_kinks() -> None:
    xs = source_x(L)
    top = 20  # same parity as the source row L - 1: the apex site sits on the source column
    x_edge = (top - np.arange(top + 1)) / 2.0
    heap = heap_from_edges(L, x_edge, x_edge, xs)
    surf = surface(heap)
    np.testing.assert_array_equal(surf.j, np.arange(top + 1))
    np.testing.assert_allclose(surf.h, np.arange(top + 1) * ROW_HEIGHT + DEFAULT_H_OFFSET)
    np.testing.assert_array_equal(surf.x_right, x_edge)
    np.testing.assert_array_equal(surf.x_left, x_edge)
    # slope dh/dx of the outline is exactly tan 60 deg
    slope = np.polyfit(surf.x_right, surf.h, 1)[0]
    assert np.degrees(np.arctan(-slope)) == pytest.approx(60.0, abs=1e-9)
    rho = kink_density([surf], bin_width=3.0)
    assert (rho["n_steps"] > 0).sum() >= 5
    np.testing.assert_array_equal(rho.loc[rho["n_steps"] > 0, "rho"].to_numpy(), 0.0)
    np.testing.assert_array_equal(rho["rho0"].to_numpy(), 0.0)


@settings(max_examples=25, deadline=None)
@given(
    # at most one kink per row keeps the heap (width <= 18) inside the 47-site box
    kinks=st.lists(st.integers(0, 1), min_size=12, max_size=12),
    left_kinks=st.lists(st.integers(0, 1), min_size=12, max_size=12),
    bin_width=st.sampled_from([1.0, 2.0, 5.0]),
)
def test_known_kinks_are_recovered(kinks: list[int], left_kinks: list[int], bin_width: float) -> None:
    top = 12
    xs = source_x(L)
    k_r = np.array(kinks, dtype=float)
    k_l = np.array(left_kinks, dtype=float)
    right = edges_with_kinks(top, k_r, 0.0)
    left = edges_with_kinks(top, k_l, 0.0)
    surf = surface(heap_from_edges(L, right, left, xs))
    np.testing.assert_array_equal(surf.x_right, right)
    np.testing.assert_array_equal(surf.x_left, left)

    out = kink_density([surf], bin_width=bin_width)
    # expected: kinks of step j (rows j, j+1) sit at the mid-height of the two rows
    h_mid = (np.arange(top) + 0.5) * ROW_HEIGHT + DEFAULT_H_OFFSET
    b = np.floor(h_mid / bin_width).astype(int)
    both = np.concatenate([k_r, k_l])
    bb = np.concatenate([b, b])
    exp = pd.Series(both).groupby(bb).mean() / ROW_HEIGHT
    got = out.set_index(np.floor(out["h"] / bin_width).astype(int))["rho"]
    np.testing.assert_allclose(got.loc[exp.index].to_numpy(), exp.to_numpy(), rtol=1e-12)
    np.testing.assert_allclose(out["rho_net"].to_numpy(), out["rho"].to_numpy(), rtol=1e-12)
    # total: integral of rho over h equals the number of kinks per side
    total = float((out["rho"] * out["n_steps"]).sum() * ROW_HEIGHT / 2)
    assert total == pytest.approx((k_r.sum() + k_l.sum()) / 2)


@settings(max_examples=20, deadline=None)
@given(shift=st.integers(-6, 6), top=st.integers(4, 16))
def test_shift_equivariance(shift: int, top: int) -> None:
    """Moving the heap by d columns adds d to x_right and subtracts d from x_left."""
    xs = source_x(L)
    rng = np.random.default_rng(top)
    right = edges_with_kinks(top, rng.integers(0, 2, top).astype(float), 0.0)
    heap = heap_from_edges(L, right, right, xs)
    moved = np.zeros_like(heap)
    if shift >= 0:
        moved[:, shift:] = heap[:, : L - shift]
    else:
        moved[:, :shift] = heap[:, -shift:]
    a, b = surface(heap), surface(moved)
    np.testing.assert_array_equal(b.x_right, a.x_right + shift)
    np.testing.assert_array_equal(b.x_left, a.x_left - shift)
    np.testing.assert_array_equal(b.h, a.h)


def test_blocked_outermost_density() -> None:
    xs = source_x(L)
    top = 10
    x_edge = (top - np.arange(top + 1)) / 2.0
    heap = heap_from_edges(L, x_edge, x_edge, xs)
    surf0 = surface(heap)
    blocked = np.zeros_like(heap)
    # block the right outermost particle of rows 0, 2, 4 and an interior one (not on the surface)
    for j in (0, 2, 4):
        i = int(np.flatnonzero(heap[j])[-1])
        blocked[j, i] = True
    blocked[1, int(np.flatnonzero(heap[1])[1])] = True
    surf = surface(heap, blocked)
    np.testing.assert_array_equal(np.flatnonzero(surf.blocked_right), [0, 2, 4])
    assert not surf.blocked_left.any()
    out = kink_density([surf], bin_width=100.0)
    # 3 blocked among 2 * 11 outermost particles
    assert out["rho0"].iloc[0] == pytest.approx(3 / 22 / ROW_HEIGHT)
    assert np.array_equal(surf0.x_right, surf.x_right)


def test_rows_with_gaps_and_h_offset() -> None:
    heap = np.zeros((L, L), dtype=bool)
    heap[0, 10:30] = True
    heap[3, 20] = True  # row 3 alone: rows 1, 2 empty
    surf = surface(heap, h_offset=0.0)
    np.testing.assert_array_equal(surf.j, [0, 3])
    np.testing.assert_allclose(surf.h, [0.0, 3 * ROW_HEIGHT])
    xs = source_x(L)
    assert surf.x_right[0] == 29 - xs and surf.x_left[0] == xs - 10
    assert surf.x_right[1] == 20.5 - xs
    with pytest.raises(InputError, match="adjacent"):
        kink_density([surf])  # no two adjacent rows


def test_surface_table_units_and_keys() -> None:
    xs = source_x(L)
    x_edge = (8 - np.arange(9)) / 2.0
    s = surface(heap_from_edges(L, x_edge, x_edge, xs))
    tab = surface_table({"0": s, "1": s}, time=80.0)
    assert tab.attrs["units"] == {"h": "lattice", "x": "lattice", "time": "steps"}
    assert tab.groupby(["sample", "time", "side"]).ngroups == 4
    assert set(tab["time"]) == {80.0}
    assert "h_origin" in tab.attrs
    right0 = tab[(tab["sample"] == "0") & (tab["side"] == "right")]
    np.testing.assert_array_equal(right0["x"].to_numpy(), x_edge)


def test_bad_input() -> None:
    with pytest.raises(InputError, match="2-D"):
        surface(np.zeros(5, dtype=bool))
    with pytest.raises(InputError, match="shape"):
        surface(np.zeros((4, 4), dtype=bool), np.zeros((4, 5), dtype=bool))
    with pytest.raises(InputError, match="bin_width"):
        kink_density([], bin_width=0.0)
    with pytest.raises(InputError, match="at least one"):
        kink_density([])


def _table_at_times(shifts: dict[float, float], f) -> object:
    h = np.arange(1, 30) * ROW_HEIGHT
    items = []
    for t, c in shifts.items():
        from sim.measure import LatticeSurface

        x = f(h) + c
        b = np.zeros(h.shape, dtype=bool)
        items.append(("0", t, LatticeSurface(np.arange(1, 30), h, x, x, b, b)))
    return surface_table(items)


def test_shift_collapse_exact_shift() -> None:
    tab = _table_at_times({100.0: -3.0, 200.0: -1.5, 300.0: 0.0}, lambda h: (30 - h) / np.sqrt(3) + 3 * np.log(30 / h))
    out = shift_collapse(tab)
    np.testing.assert_allclose(out["shift"].to_numpy(), [-3.0, -1.5])
    np.testing.assert_allclose(out["rms_residual"].to_numpy(), 0.0, atol=1e-12)


def test_shift_collapse_detects_shape_change() -> None:
    h = np.arange(1, 30) * ROW_HEIGHT
    from sim.measure import LatticeSurface

    b = np.zeros(h.shape, dtype=bool)
    x_ref = (30 - h) / np.sqrt(3)
    x_t = x_ref + 0.1 * (h - h.mean())  # a tilt: no shift can superpose it
    tab = surface_table([("0", 1.0, LatticeSurface(np.arange(1, 30), h, x_t, x_t, b, b)), ("0", 2.0, LatticeSurface(np.arange(1, 30), h, x_ref, x_ref, b, b))])
    out = shift_collapse(tab)
    expected = 0.1 * np.sqrt(np.mean((h - h.mean()) ** 2))
    assert out["rms_residual"].iloc[0] == pytest.approx(expected, rel=1e-9)
    assert out["shift"].iloc[0] == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(InputError, match="two or more"):
        shift_collapse(tab[tab["time"] == 1.0])


def test_kink_density_h_max_cuts_rows_and_steps_alike():
    from sim.measure import LatticeSurface, kink_density

    rows = np.arange(40)
    h = (rows + 1) * math.sqrt(3) / 2
    x = 40.0 - 0.5 * rows  # a perfect facet: no kinks
    x[10] += 1.0  # one kink at row 10
    surf = LatticeSurface(j=rows, h=h, x_right=x, x_left=x.copy(), blocked_right=np.zeros(40, bool), blocked_left=np.zeros(40, bool))
    full = kink_density([surf], bin_width=8.0)
    cut = kink_density([surf], bin_width=8.0, h_max=20.0)
    assert cut["h"].max() <= 20.0 + 8.0
    np.testing.assert_allclose(cut["rho"].to_numpy(), full["rho"].to_numpy()[: len(cut)])


def test_between_surface_interval_of_rho0_and_rho() -> None:
    from scipy import stats

    xs = source_x(L)
    top = 10
    x_edge = (top - np.arange(top + 1)) / 2.0
    heap = heap_from_edges(L, x_edge, x_edge, xs)
    fractions = []
    surfs = []
    for n_blocked in (0, 2, 5):  # right outermost particle of the first n rows blocked
        blocked = np.zeros_like(heap)
        for j in range(n_blocked):
            blocked[j, int(np.flatnonzero(heap[j])[-1])] = True
        surfs.append(surface(heap, blocked))
        fractions.append(n_blocked / 22 / ROW_HEIGHT)  # of 2 * 11 outermost particles
    out = kink_density(surfs, bin_width=100.0)
    row = out.iloc[0]
    f = np.array(fractions)
    assert row["rho0"] == pytest.approx(f.mean())
    assert row["rho0_ci95"] == pytest.approx(stats.t.ppf(0.975, 2) * f.std(ddof=1) / math.sqrt(3))
    assert row["n_surfaces"] == 3
    assert row["rho_ci95"] == pytest.approx(0.0)  # the same perfect facet three times: no kinks, no spread
    one = kink_density(surfs[:1], bin_width=100.0).iloc[0]
    assert math.isnan(one["rho0_ci95"]) and one["n_surfaces"] == 1

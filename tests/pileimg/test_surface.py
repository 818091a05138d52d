"""Surface extraction: exact edges, synthetic heaps with known truth, flags, invariances."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pileimg import surface
from pileimg.errors import InputError, NoHeapError
from pileimg.surface import (
    DEFAULT_METHOD,
    SUBPIXEL_METHODS,
    extract_surface,
    refine_surface,
    subtract_background,
)
from pileimg.synthetic import HeapScene, render_frame


def _edge_image(y_edge: np.ndarray, height: int, *, lo: float = 40.0, hi: float = 170.0) -> np.ndarray:
    """Float image of a sharp step whose column j is covered below ``y_edge[j]`` (exact pixel areas).

    Pixel centres at integer rows: pixel i spans [i - 0.5, i + 0.5]; coverage = clip(i + 0.5 - y, 0, 1).
    """
    rows = np.arange(height, dtype=float)[:, None]
    cov = np.clip(rows + 0.5 - y_edge[None, :], 0.0, 1.0)
    return lo + (hi - lo) * cov


def _ramp_edge(width: int = 400, height: int = 300) -> np.ndarray:
    """A gently sloped straight edge with a different sub-pixel phase in every column."""
    j = np.arange(width, dtype=float)
    return 120.3 + 0.137 * j


@pytest.mark.parametrize(
    "method, tol_max",
    [
        ("area", 1e-5),  # the area-equivalent edge is the definition of the surface: exact
        ("linear", 1.5 - 2**0.5 + 1e-6),  # linear interpolation across a one-pixel ramp: max error 1.5 - sqrt(2)
        ("threshold", 0.5 + 1e-9),  # integer crossing reported at the pixel boundary
        ("parabola", 0.17),
        ("erf", 0.14),  # a sharp step is not a Gaussian-blurred one
        ("mass", 1e-5),  # summed intensity: exact, as the area-equivalent edge
    ],
)
def test_sharp_sloped_edge_noise_free(method, tol_max):
    y = _ramp_edge()
    img = _edge_image(y, 300)
    s = extract_surface(img, method=method, smooth_columns=1, smooth_passes=0)
    assert s.valid.mean() > 0.85
    e = (s.y - y)[s.valid]
    assert np.abs(e).max() <= tol_max


def _truth_mask(truth, *, min_thickness: float = 4.0, apex_margin: float = 3.0) -> np.ndarray:
    """Columns scored: heap thicker than ``min_thickness`` px over the plate, away from the apex kink.

    At the apex the model surface has a slope discontinuity (a kink narrower than a pixel), which
    the 3-column smoothing rounds by up to 2/3 px; the thin foot is scored separately.
    """
    yt = truth.y_true_px
    cols = np.arange(yt.size)
    return np.isfinite(yt) & (truth.base_y_of_x - yt > min_thickness) & (np.abs(cols - truth.apex_x_px) > apex_margin)


@pytest.mark.parametrize("method, tol_rms", [("linear", 0.05), ("area", 0.06), ("parabola", 0.04), ("erf", 0.04),
                                             ("mass", 0.01)])
def test_blurred_edge_noise_free(method, tol_rms):
    scene = _moderate_scene(noise_sigma=0.0, illumination_gradient=(0.0, 0.0))
    img, truth = render_frame(scene, 0.0, float_image=True)
    s = extract_surface(img, method=method, base_y=truth.base_y_px)
    m = _truth_mask(truth)
    assert s.valid[m].mean() >= 0.99
    e = (s.y - truth.y_true_px)[m & s.valid]
    assert np.sqrt(np.mean(e**2)) <= tol_rms


def test_methods_listed_and_default():
    from pileimg.subpixel import EDGE_METHODS

    assert DEFAULT_METHOD in SUBPIXEL_METHODS
    assert set(SUBPIXEL_METHODS) >= {"threshold", "linear", "erf"}
    assert tuple(EDGE_METHODS) == SUBPIXEL_METHODS  # one function per listed method
    with pytest.raises(InputError, match="sub-pixel method"):
        extract_surface(_edge_image(_ramp_edge(), 300), method="magic")


def _moderate_scene(**kw) -> HeapScene:
    base = dict(width=800, height=560, h_m_cm=8.0, base_y_px=500.0, noise_sigma=4.0, blur_sigma_px=1.0,
                illumination_gradient=(0.4, 0.2), cell_x_px=(20.0, 780.0))
    base.update(kw)
    return HeapScene(**base)


def _errors(scene: HeapScene, method: str, seed: int = 1, **kw):
    img, truth = render_frame(scene, 0.0, rng=np.random.default_rng(seed))
    s = extract_surface(img, heap_brighter=scene.heap_brightness == "brighter", method=method,
                        base_y=truth.base_y_px, **kw)
    return s, truth.y_true_px, _truth_mask(truth)


@pytest.mark.parametrize("method", [DEFAULT_METHOD, "erf"])
def test_moderate_noise_rms_below_a_tenth_of_a_pixel(method):
    # noise 4 grey levels on a contrast of 130 (SNR ~ 30), 1 px blur, 40%/20% illumination gradients, cell walls
    s, yt, heap = _errors(_moderate_scene(), method)
    assert s.valid[heap].mean() >= 0.98
    e = (s.y - yt)[heap & s.valid]
    assert np.sqrt(np.mean(e**2)) <= 0.10
    assert abs(e.mean()) <= 0.03


def test_darker_heap_is_found_too():
    s, yt, heap = _errors(_moderate_scene(heap_brightness="darker", background_level=200.0, contrast=130.0,
                                          plate_level=120.0), DEFAULT_METHOD)
    e = (s.y - yt)[heap & s.valid]
    assert s.valid[heap].mean() >= 0.98
    assert np.sqrt(np.mean(e**2)) <= 0.10


def test_foot_apex_and_no_outliers():
    scene = _moderate_scene()
    img, truth = render_frame(scene, 0.0, rng=np.random.default_rng(1))
    s = extract_surface(img, base_y=truth.base_y_px)
    yt = truth.y_true_px
    thick = truth.base_y_of_x - yt
    ok = s.valid & np.isfinite(yt)
    # flag, don't guess: no valid column is far off, the thin foot and the apex kink included
    assert np.abs(s.y - yt)[ok].max() <= 1.0
    # flag, don't guess: a foot thinner than the level window (3 px) over the plate is not measured
    assert not s.valid[np.isfinite(yt) & (thick < 2.5)].any()
    # outside the glass cell there is no heap: those columns are not valid
    cols = np.arange(yt.size)
    assert not s.valid[(cols < 14)].any() and not s.valid[(cols > 786)].any()


def test_grain_texture_error_is_a_fraction_of_a_grain():
    # 2 mm grains = 8 px with 30% shading: the apparent edge follows the grains; stated bound 0.5 px = 1/16 grain
    s, yt, heap = _errors(_moderate_scene(grain_size_cm=0.2), DEFAULT_METHOD, grain_px=8.0)
    assert s.valid[heap].mean() >= 0.97
    e = (s.y - yt)[heap & s.valid]
    assert np.sqrt(np.mean(e**2)) <= 0.5
    assert abs(e.mean()) <= 0.1


def test_no_heap_is_an_outcome_of_its_own_type():
    rng = np.random.default_rng(0)
    img = (60 + rng.normal(0, 3, (300, 400))).clip(0, 255).astype(np.uint8)
    with pytest.raises(NoHeapError, match="no heap"):
        extract_surface(img)
    # a bare plate: a bright/dark edge that is no heap's
    img[250:] = 200
    with pytest.raises(NoHeapError, match="no heap"):
        extract_surface(img, base_y=249.5)


def test_heap_touching_the_roi_top_is_flagged_and_those_columns_invalid():
    scene = _moderate_scene(noise_sigma=2.0)
    img, truth = render_frame(scene, 0.0, rng=np.random.default_rng(2))
    y_apex = float(np.nanmin(truth.y_true_px))
    roi = (0, int(y_apex) + 40, 800, 560)  # cuts through the top of the heap
    s = extract_surface(img, roi=roi, base_y=truth.base_y_px)
    assert s.touches_top and s.touches_edge
    cut = truth.y_true_px < roi[1] + 1
    assert not s.valid[cut].any()
    full = extract_surface(img, base_y=truth.base_y_px)
    assert not full.touches_top


def test_roi_and_base_checks():
    img = _edge_image(_ramp_edge(), 300)
    with pytest.raises(InputError, match="roi"):
        extract_surface(img, roi=(0, 0, 500, 300))
    with pytest.raises(InputError, match="base row"):
        extract_surface(img, base_y=1000.0)
    with pytest.raises(InputError, match="2-D"):
        extract_surface(np.zeros((4, 5, 6, 7)))


def test_colour_input_is_accepted():
    img = _edge_image(_ramp_edge(), 300).astype(np.uint8)
    rgb = np.repeat(img[:, :, None], 3, axis=2)
    a = extract_surface(img)
    b = extract_surface(rgb)
    np.testing.assert_allclose(a.y, b.y, equal_nan=True)


@settings(max_examples=8, deadline=None)
@given(dy=st.integers(min_value=1, max_value=9), seed=st.integers(0, 1000))
def test_vertical_shift_equivariance(dy, seed):
    rng = np.random.default_rng(seed)
    y = _ramp_edge() + 0.3 * np.sin(np.arange(400) / 7.0)
    img = _edge_image(y, 300) + rng.normal(0, 3, (300, 400))
    shifted = np.vstack([np.repeat(img[:1], dy, axis=0), img[:-dy]])
    a = extract_surface(img, method="linear")
    b = extract_surface(shifted, method="linear")
    both = a.valid & b.valid
    assert both.mean() > 0.95
    d = np.abs(b.y[both] - (a.y[both] + dy))
    # the coarse grid is not shift-invariant, the refinement is: identical results in nearly all
    # columns (a noisy column may settle on a neighbouring crossing)
    assert np.mean(d < 1e-9) >= 0.99
    assert d.max() <= 0.05


def test_deterministic():
    img, _ = render_frame(_moderate_scene(), 0.0, rng=np.random.default_rng(5))
    a = extract_surface(img, method="erf")
    b = extract_surface(img, method="erf")
    np.testing.assert_array_equal(a.y, b.y)
    np.testing.assert_array_equal(a.valid, b.valid)


def test_background_subtraction_removes_uneven_light():
    # strong light gradients (80% across, 40% down; no saturation), noise 2
    scene = _moderate_scene(illumination_gradient=(0.8, 0.4), noise_sigma=2.0, background_level=40.0,
                            contrast=100.0, plate_level=90.0)
    img, truth = render_frame(scene, 0.0, rng=np.random.default_rng(3))
    # the empty cell: the same plate, walls and light, the (tiny) heap far outside the frame
    empty = HeapScene(**{**scene.to_dict(), "h_m_cm": 0.05, "l_e_cm": 0.0, "apex_x_px": -5000.0})
    bg, _ = render_frame(empty, 0.0, rng=np.random.default_rng(4))
    corr = subtract_background(img, bg, heap_brighter=True)
    assert corr.dtype == np.float32
    s = extract_surface(corr, base_y=truth.base_y_px)
    heap = _truth_mask(truth)
    e = (s.y - truth.y_true_px)[heap & s.valid]
    assert s.valid[heap].mean() > 0.97
    assert np.sqrt(np.mean(e**2)) <= 0.15
    with pytest.raises(InputError, match="background"):
        subtract_background(img, bg[:-1], heap_brighter=True)


def test_refine_surface_flags_low_contrast_columns():
    y = _ramp_edge()
    img = _edge_image(y, 300)
    img[:, 100:150] = 40.0  # no edge in these columns
    rng = np.random.default_rng(0)
    img = img + rng.normal(0, 1.0, img.shape)
    yv, ok, contrast, noise = refine_surface(img, y, np.ones(400, bool), method="linear", half_window=10)
    assert not ok[105:145].any()
    assert ok[:95].all() and ok[155:].all()
    assert 0.5 < noise < 2.0


@pytest.mark.parametrize("method", SUBPIXEL_METHODS)
def test_a_band_shorter_than_the_level_window_flags_every_column(method):
    # +-3 rows hold no crossing with both levels 3 rows away: flagged, never read past the band's end
    y = _ramp_edge()
    img = _edge_image(y, 300)
    yv, ok, contrast, _ = refine_surface(img, y, np.ones(400, bool), method=method, half_window=3, level_offset=3)
    assert not ok.any() and np.isnan(yv).all()
    assert np.isfinite(contrast).all()  # measured, for the record


# --- the fast building blocks against plain numpy references --------------------------------


def test_roi_view_and_copy_give_the_same_surface():
    img, truth = render_frame(_moderate_scene(), 0.0, rng=np.random.default_rng(6))
    roi = (30, 40, 770, 540)
    a = extract_surface(img, roi=roi, base_y=truth.base_y_px)
    copy = np.ascontiguousarray(img[roi[1]:roi[3], roi[0]:roi[2]])
    b = extract_surface(copy, base_y=truth.base_y_px - roi[1])
    np.testing.assert_array_equal(a.valid, b.valid)
    np.testing.assert_array_equal(a.y, b.y + roi[1])


def test_largest_component_reaching_the_base_is_the_heap():
    img = np.full((200, 240), 30, np.uint8)
    img[40:200, 20:60] = 200  # reaches the base, smaller
    img[90:200, 100:220] = 200  # reaches the base, larger
    img[10:30, 150:230] = 200  # larger than the first, but floating
    mask, f = surface.segment_heap(img, scale=4)
    assert mask[-1, 110 // f] and not mask[-1, 40 // f] and not mask[20 // f, 190 // f]
    img[150:200] = 30  # nothing reaches the base: the largest component
    mask, f = surface.segment_heap(img, scale=4)
    assert mask[100 // f, 150 // f] and not mask[20 // f, 190 // f]


# --- the mass method: bias at the thin foot, under grain texture, and in the fitted tail ----------


def _foot_scene(blur: float, **kw) -> HeapScene:
    # a polenta-like tail (l_e = 6 px) meeting a plate darker than the heap
    return HeapScene(**{**dict(width=800, height=420, h_m_cm=6.0, base_y_px=380.3, blur_sigma_px=blur, l_e_cm=0.15,
                               cell_x_px=(20.0, 780.0)), **kw})


@pytest.mark.parametrize("blur, tol", [(0.7, 0.03), (1.5, 0.05)])
def test_mass_thin_foot_over_a_plate(blur, tol):
    img, truth = render_frame(_foot_scene(blur), 0.0, float_image=True)
    th = truth.base_y_of_x - truth.y_true_px
    foot = np.isfinite(truth.y_true_px) & (th > 2.5) & (th < 8)
    errs = {}
    for method in ("linear", "mass"):
        s = extract_surface(img, method=method, base_y=truth.base_y_px)
        assert s.valid[foot].mean() >= 0.8
        errs[method] = (s.y - truth.y_true_px)[foot & s.valid]
    # stated bound: the foot's rows within tol px, where the mid-level crossing is off by 0.1-1 px
    assert np.abs(errs["mass"]).max() <= tol
    assert np.abs(errs["linear"]).max() > 2 * tol


def test_mass_is_not_pulled_onto_bright_grains():
    # 2 mm grains (8 px, 35% shading): over independent textures the flank's mean error is a few
    # hundredths of a pixel (measured +0.006 +- 0.009 over 12 textures); a local heap level gives +0.07
    means = []
    for seed in range(4):
        scene = _moderate_scene(grain_size_cm=0.2, texture_contrast=0.35, noise_sigma=2.0)
        img, truth = render_frame(scene, 0.0, rng=np.random.default_rng(100 + seed))
        s = extract_surface(img, method="mass", base_y=truth.base_y_px, grain_px=8.0)
        yt = truth.y_true_px
        flank = _truth_mask(truth, min_thickness=20.0, apex_margin=30.0) & s.valid
        means.append(np.mean((s.y - yt)[flank]))
    assert abs(np.mean(means)) <= 0.03


def _tail_fit(scene: HeapScene, method: str) -> tuple[float, float]:
    """Relative errors of gamma and l_e of a dry fit to two frames, both sides, true base and apex."""
    import warnings

    from pileimg.fit import fit_tail

    hh, xx, gg = [], [], []
    for k, shift in enumerate((0.0, 2.5)):
        img, tr = render_frame(scene, shift, float_image=True)
        s = extract_surface(img, method=method, base_y=tr.base_y_px, roi=(24, 0, scene.width - 24, scene.height))
        v = s.valid
        h = (tr.base_y_px - s.y[v]) / scene.px_per_cm_y
        u = (s.columns[v] - tr.apex_x_px) / scene.px_per_cm_x
        for side, sign in (("left", -1.0), ("right", 1.0)):
            m = (sign * u > 0.1) & (h > 1.0 / scene.px_per_cm_y)
            hh.append(h[m])
            xx.append(sign * u[m])
            gg += [f"{k}/{side}"] * int(m.sum())
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit = fit_tail(np.concatenate(hh), np.concatenate(xx), groups=np.array(gg))
    return fit.params["gamma"].value / scene.gamma - 1.0, fit.params["l_e"].value / scene.l_e_cm - 1.0


@pytest.mark.parametrize("blur", [0.7, 1.5])
def test_mass_tail_fit_is_unbiased(blur):
    # polenta (l_e = 1.5 mm = 6 px at 40 px/cm), noise-free: the mid-level crossing gives l_e +1.7% (0.7 px
    # blur) and +4% (1.5 px); stated bounds for mass: gamma within 0.05%, l_e within 0.6%
    scene = HeapScene(width=880, height=360, h_m_cm=7.0, base_y_px=330.5, blur_sigma_px=blur, cell_x_px=(16.0, 864.0))
    g, le = _tail_fit(scene, "mass")
    assert abs(g) <= 5e-4 and abs(le) <= 6e-3
    g_lin, le_lin = _tail_fit(scene, "linear")
    assert le_lin > 0.01


@pytest.mark.parametrize("plate, field", [(6.3, None), (12.3, 0), (12.3, 1)])
def test_mass_keeps_the_foot_over_a_plate_a_few_rows_tall(plate, field):
    # the plate ends at the image's bottom a few rows below the base: a thin plate, or a field of an
    # interlaced frame (half the rows). mass's band runs past the bottom there; it used to flag every
    # column within its band height (24 rows) of the bottom, the whole tail of a field (measured
    # valid 1.0, 1.0, 0.83 of the foot, rows within 0.021 px; before, 0)
    scene = HeapScene(width=800, height=200, h_m_cm=3.0, base_y_px=200 - plate, blur_sigma_px=0.7,
                      cell_x_px=(20.0, 780.0))
    img, truth = render_frame(scene, 0.0, float_image=True)
    th = truth.base_y_of_x - truth.y_true_px
    if field is None:
        s = extract_surface(img, method="mass", base_y=truth.base_y_px)
        yt = truth.y_true_px
    else:
        s = extract_surface(img[field::2], method="mass", base_y=(truth.base_y_px - field) / 2)
        yt = (truth.y_true_px - field) / 2
    foot = np.isfinite(yt) & (th > (5.0 if field is not None else 2.5)) & (th < 16)
    assert s.valid[foot].mean() >= 0.75
    assert np.abs((s.y - yt)[foot & s.valid]).max() <= 0.03



def test_faint_ringing_above_a_bare_tilted_plate_is_not_surface():
    # a codec flattens the background (measured noise 0) and rings 2-3 grey levels just above the
    # plate; with a tilted plate those columns lie in the heap mask, and without the relative
    # contrast cut 84 of them passed as surface 6 px above the base (seed-13 calibration scenes 11, 117)
    sc = HeapScene(width=800, height=300, h_m_cm=4.0, base_y_px=262.5, l_e_cm=0.1, grain_size_cm=0.2, tilt_deg=-1.0,
                   texture_contrast=0.35, blur_sigma_px=1.0, cell_x_px=(20.0, 780.0))
    img, truth = render_frame(sc, 0.0, rng=np.random.default_rng(1))
    img = img.astype(np.float32)
    j = np.arange(sc.width)
    heap_h = truth.base_y_of_x - truth.y_true_px
    bare = (np.isnan(truth.y_true_px) | (heap_h < 0.5)) & (j > 40) & (j < 760)
    img[np.rint(truth.base_y_of_x[bare]).astype(int) - 6, j[bare]] += 3.0
    s = extract_surface(img, base_y=truth.base_y_of_x, grain_px=8.0)
    assert s.noise == 0.0
    assert not s.valid[bare[s.columns]].any()
    # the heap itself keeps its columns (above 2.5 px, where the plate leaves room for its level)
    heap = np.isfinite(heap_h) & (heap_h > 3.0)
    assert s.valid[heap[s.columns]].mean() >= 0.95

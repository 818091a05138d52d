"""Interlaced fields: combing measured on the heap surface, and capture times."""

from __future__ import annotations

import numpy as np
import pytest

from pileimg.errors import InputError
from pileimg.fields import COMB_THRESHOLD_PX, field_motion, field_time
from pileimg.synthetic import HeapScene, render_frame


def test_field_time_follows_capture_order():
    assert field_time(7, None) == 7.0
    assert (field_time(7, 0, "tff"), field_time(7, 1, "tff")) == (7.0, 7.5)
    assert (field_time(7, 1, "bff"), field_time(7, 0, "bff")) == (7.0, 7.5)
    with pytest.raises(InputError):
        field_time(1, 0, "top")


@pytest.mark.parametrize("shift_bottom, combed", [(0.0, False), (0.3, False), (2.0, True), (-2.0, True)])
def test_field_motion(shift_bottom, combed):
    hs = HeapScene(width=480, height=320, px_per_cm_x=30.0, px_per_cm_y=30.0, h_m_cm=4.5, base_y_px=302.0,
                   noise_sigma=2.0, blur_sigma_px=1.0, grain_size_cm=0.2, interlaced=True)
    img, _ = render_frame(hs, 0.0, rng=np.random.default_rng(0), shift_px_bottom=shift_bottom)
    m = field_motion(img, heap_brighter=True, base_rows=np.full(480, 302.0), grain_px=6.0)
    assert m.combed is combed and m.n_columns > 100
    # an outward shift s raises the straight flanks by gamma * s rows (less near the foot): y decreases
    if shift_bottom:
        assert 0.7 <= m.median_px / (-0.98 * shift_bottom) <= 1.05
    else:
        assert abs(m.median_px) < 0.05
    assert COMB_THRESHOLD_PX == 0.5

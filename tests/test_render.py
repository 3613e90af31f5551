"""The fast paths of `render`: the image symlog and the value gather agree with plain numpy."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from isp_studio import render

VALUES = st.one_of(
    st.floats(-(2.0**100), 2.0**100, width=32), st.sampled_from([-np.inf, np.inf, 0.0, -0.0])
)


@given(arrays(np.float32, st.tuples(st.integers(1, 9), st.integers(1, 9)), elements=VALUES))
def test_the_image_symlog_is_the_exact_one_within_float32_resolution(image):
    fast = render.symlog(image)
    exact = np.sign(image) * np.log10(np.abs(image).astype(np.float64) + 1.0, dtype=np.float64)
    infinite = np.isinf(image)
    assert fast.dtype == np.float32 and fast.shape == image.shape
    assert np.array_equal(fast[infinite], image[infinite])
    assert np.allclose(fast[~infinite], exact[~infinite], rtol=1e-6, atol=1e-6)
    row = render.symlog(image.ravel())  # 1-D: numpy's log1p
    assert np.allclose(fast.ravel(), row, rtol=1e-6, atol=1e-6, equal_nan=False)


@given(st.integers(1, 600), st.integers(0, 2**32 - 1))
def test_gather_values_is_the_table_lookup(count, seed):
    rng = np.random.default_rng(seed)
    table = rng.normal(size=count).astype(np.float32)
    table[rng.random(count) < 0.2] = -np.inf
    labels = rng.integers(0, count, size=(7, 11)).astype(np.uint16)
    assert np.array_equal(render.gather_values(table, labels), table[labels])

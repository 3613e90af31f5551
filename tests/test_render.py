"""`render`: the fast paths agree with plain numpy, and a crop is drawn as the whole image is."""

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


@given(
    st.integers(2, 40),  # height
    st.integers(1, 30),  # width
    st.integers(0, 39),  # band start
    st.integers(1, 12),  # band height
    st.integers(-1, 30),  # chosen column (-1: blocked)
    st.integers(-1, 30),  # desired column
    st.data(),
)
def test_an_overlay_drawn_on_a_crop_is_the_crop_of_the_overlay(
    height, width, start, size, chosen, desired, data
):
    band = slice(min(start, height - 1), min(start + size, height))
    first = data.draw(st.integers(0, band.start), label="first row")
    last = data.draw(st.integers(band.stop, height), label="last row")
    whole = np.zeros((height, width, 3), dtype=np.uint8)
    render.draw_overlay(whole, band=band, chosen_column=chosen, desired_column=desired)
    crop = np.zeros((last - first, width, 3), dtype=np.uint8)
    render.draw_overlay(
        crop, band=band, chosen_column=chosen, desired_column=desired, first_row=first
    )
    assert np.array_equal(crop, whole[first:last])


def test_the_overlay_dashes_the_desired_column_in_six_row_runs() -> None:
    image = np.zeros((14, 3, 3), dtype=np.uint8)
    render.draw_overlay(image, band=slice(0, 14), chosen_column=-1, desired_column=1)
    dashed = np.all(image[:, 1] == render.DESIRED_RGB, axis=1)
    # Dashes over the band's edges too: rows 0-5 and 12-13, the gap 6-11.
    assert dashed.tolist() == [True] * 6 + [False] * 6 + [True] * 2
    crop = np.zeros((4, 3, 3), dtype=np.uint8)
    render.draw_overlay(crop, band=slice(0, 14), chosen_column=-1, desired_column=1, first_row=4)
    assert np.all(crop[:, 1] == render.DESIRED_RGB, axis=1).tolist() == [True, True, False, False]


def test_label_colours_of_a_crop_are_the_crop_of_the_whole_image() -> None:
    labels = ((np.arange(12 * 9).reshape(12, 9) * 7) % 299 + 1).astype(np.uint16)
    labels[:, :3] = 0  # nothing hit: the backdrop shows
    labels[0, 5] = labels[11, 8] = 299
    colours = render.LabelColours()
    whole = colours.image(labels, 300)  # more labels than the first palette has
    assert whole.shape == (12, 9, 3)
    assert np.array_equal(colours.image(labels, 300, slice(4, 9)), whole[4:9])
    # Label 0 shows the sky above the middle row and the ground below it.
    assert np.all(whole[:6, 0] == render.SKY_RGB) and np.all(whole[6:, 0] == render.GROUND_RGB)
    # The same label has the same colour wherever it is, and two labels differ.
    assert np.array_equal(whole[0, 5], whole[11, 8])
    assert np.array_equal(whole[0, 5], render.label_palette(300)[299])
    assert not np.array_equal(whole[0, 4], whole[0, 5])

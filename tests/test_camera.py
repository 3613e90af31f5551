"""PinholeCamera: columns <-> bearings, rows <-> heights and ground range."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from isp_studio.isp.camera import PinholeCamera

WIDTH_PX, HEIGHT_PX, HFOV_DEG = 640, 480, 90.0


@pytest.fixture
def camera() -> PinholeCamera:
    return PinholeCamera.from_hfov(WIDTH_PX, HEIGHT_PX, HFOV_DEG)


def test_from_hfov_sets_the_intrinsics():
    cam = PinholeCamera.from_hfov(640, 480, 90.0)
    assert cam.fx_px == pytest.approx(320.0, rel=1e-12)
    assert (cam.cx_px, cam.cy_px) == (320.0, 240.0)
    narrow = PinholeCamera.from_hfov(100, 50, 60.0)
    assert narrow.fx_px == pytest.approx(50.0 / math.tan(math.radians(30.0)), rel=1e-12)


@pytest.mark.parametrize("hfov_deg", [30.0, 90.0, 120.0, 170.0])
def test_image_edges_have_bearing_half_the_hfov(hfov_deg):
    cam = PinholeCamera.from_hfov(WIDTH_PX, HEIGHT_PX, hfov_deg)
    half_rad = math.radians(hfov_deg) / 2.0
    assert cam.column_bearing(-0.5) == pytest.approx(half_rad, abs=1e-12)  # left edge
    assert cam.column_bearing(WIDTH_PX - 0.5) == pytest.approx(-half_rad, abs=1e-12)


def test_centre_columns_of_an_even_width_image_are_symmetric(camera):
    expected_rad = math.atan(0.5 / camera.fx_px)
    left, right = camera.column_bearing(np.array([WIDTH_PX // 2 - 1, WIDTH_PX // 2]))
    assert left == pytest.approx(expected_rad, rel=1e-12)
    assert right == pytest.approx(-expected_rad, rel=1e-12)


def test_bearings_are_positive_to_the_left_and_decrease(camera):
    assert camera.column_bearing(0) > 0.0
    assert camera.column_bearing(WIDTH_PX - 1) < 0.0
    bearings = camera.bearings()
    assert bearings.shape == (WIDTH_PX,)
    assert bearings.dtype == np.float64
    assert (np.diff(bearings) < 0.0).all()
    np.testing.assert_array_equal(bearings, camera.column_bearing(np.arange(WIDTH_PX)))
    np.testing.assert_allclose(bearings, -bearings[::-1], atol=1e-15)


@given(col=st.floats(-0.5, WIDTH_PX - 0.5))
def test_column_bearing_round_trip(col):
    cam = PinholeCamera.from_hfov(WIDTH_PX, HEIGHT_PX, HFOV_DEG)
    assert cam.bearing_column(cam.column_bearing(col)) == pytest.approx(col, abs=1e-9)


@given(
    col=st.floats(-0.5, 99.5),
    hfov_deg=st.floats(5.0, 175.0),
    cx_shift_px=st.floats(-10.0, 10.0),
)
def test_column_bearing_round_trip_for_any_camera(col, hfov_deg, cx_shift_px):
    base = PinholeCamera.from_hfov(100, 80, hfov_deg)
    cam = PinholeCamera(100, 80, base.fx_px, base.cx_px + cx_shift_px, base.cy_px)
    assert cam.bearing_column(cam.column_bearing(col)) == pytest.approx(col, abs=1e-9)


def test_bearing_column_is_vectorised(camera):
    cols = np.array([[-0.5, 0.0], [319.5, 639.5]])
    np.testing.assert_allclose(camera.bearing_column(camera.column_bearing(cols)), cols, atol=1e-9)
    assert camera.bearing_column(0.0) == pytest.approx(319.5)


@pytest.mark.parametrize("bad", [math.pi / 2, -math.pi / 2, 2.0, math.nan, math.inf])
def test_bearing_column_rejects_bearings_off_the_image_plane(camera, bad):
    with pytest.raises(ValueError, match="bearing_rad"):
        camera.bearing_column(bad)
    with pytest.raises(ValueError, match="bearing_rad"):
        camera.bearing_column(np.array([0.0, bad]))


def test_column_of_bearing(camera):
    assert camera.column_of_bearing(0.0) == 320  # float column 319.5 rounds up
    assert camera.column_of_bearing(camera.column_bearing(17)) == 17
    assert camera.column_of_bearing(math.radians(45.0)) == 0
    assert camera.column_of_bearing(math.radians(-45.0)) == WIDTH_PX - 1
    # Outside the field of view, and even behind the camera, bearings clip to their side.
    assert camera.column_of_bearing(math.radians(60.0)) == 0
    assert camera.column_of_bearing(math.radians(135.0)) == 0
    assert camera.column_of_bearing(math.radians(-100.0)) == WIDTH_PX - 1
    # Bearings are wrapped first: 360° + 1 column's bearing is that column.
    assert camera.column_of_bearing(2.0 * math.pi + camera.column_bearing(200)) == 200
    cols = camera.column_of_bearing(camera.bearings())
    assert cols.dtype == np.intp
    np.testing.assert_array_equal(cols, np.arange(WIDTH_PX))
    with pytest.raises(ValueError, match="bearing_rad"):
        camera.column_of_bearing(math.nan)


def test_column_of_bearing_rounds_to_the_nearest_column(camera):
    for col in (3.2, 3.49, 3.5, 3.51, 3.8):
        assert camera.column_of_bearing(camera.column_bearing(col)) == math.floor(col + 0.5)


def test_row_of(camera):
    assert camera.row_of(0.0, 5.0) == camera.cy_px  # the optical axis hits the horizon row
    assert camera.row_of(1.0, 8.0) == pytest.approx(240.0 - 40.0)  # above: a smaller row
    assert camera.row_of(-1.0, 8.0) == pytest.approx(240.0 + 40.0)  # below: a larger row
    assert camera.row_of(3.0, math.inf) == camera.cy_px
    rows = camera.row_of(np.array([0.5, -0.5]), np.array([[2.0], [4.0]]))
    np.testing.assert_allclose(rows, [[160.0, 320.0], [200.0, 280.0]])
    with pytest.raises(ValueError, match="depth_m"):
        camera.row_of(1.0, 0.0)
    with pytest.raises(ValueError, match="depth_m"):
        camera.row_of(1.0, np.array([1.0, -2.0]))
    with pytest.raises(ValueError, match="height_m"):
        camera.row_of(math.nan, 1.0)


def test_ground_row_is_row_of_the_point_mount_height_below(camera):
    mount_m = 1.3
    depths_m = np.array([2.0, 7.5, 40.0])
    np.testing.assert_allclose(
        camera.row_of_ground_range(depths_m, mount_m), camera.row_of(-mount_m, depths_m)
    )


@given(range_m=st.floats(0.05, 1e4), mount_m=st.floats(0.1, 5.0))
def test_ground_range_round_trip(range_m, mount_m):
    cam = PinholeCamera.from_hfov(WIDTH_PX, HEIGHT_PX, HFOV_DEG)
    row = cam.row_of_ground_range(range_m, mount_m)
    assert row > cam.cy_px
    # Cancellation in row - cy costs up to cy/(row - cy) ulps, i.e. more for far ranges.
    assert cam.ground_range_of_row(row, mount_m) == pytest.approx(range_m, rel=1e-9)


@given(row=st.floats(240.001, 1e4))
def test_row_round_trip(row):
    cam = PinholeCamera.from_hfov(WIDTH_PX, HEIGHT_PX, HFOV_DEG)
    range_m = cam.ground_range_of_row(row, 1.0)
    assert cam.row_of_ground_range(range_m, 1.0) == pytest.approx(row, rel=1e-12)


def test_ground_range_of_row(camera):
    # Bottom pixel row's centre (v = 479.5) with a 1 m mount: 320 / 239.5 m.
    assert camera.ground_range_of_row(479.5, 1.0) == pytest.approx(320.0 / 239.5)
    ranges = camera.ground_range_of_row(np.array([0.0, 239.5, 240.0, 240.5, math.inf]), 2.0)
    assert ranges.tolist()[:3] == [math.inf, math.inf, math.inf]  # at or above the horizon
    assert ranges[3] == pytest.approx(1280.0)
    assert ranges[4] == 0.0
    assert camera.row_of_ground_range(math.inf, 1.0) == camera.cy_px
    assert (np.diff(camera.ground_range_of_row(np.arange(241.0, 480.0), 1.0)) < 0.0).all()


def test_ground_range_validation(camera):
    with pytest.raises(ValueError, match="row"):
        camera.ground_range_of_row(math.nan, 1.0)
    with pytest.raises(ValueError, match="range_m"):
        camera.row_of_ground_range(0.0, 1.0)
    with pytest.raises(ValueError, match="range_m"):
        camera.row_of_ground_range(np.array([1.0, math.nan]), 1.0)
    for bad_mount in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="mount_height_m"):
            camera.ground_range_of_row(300.0, bad_mount)
        with pytest.raises(ValueError, match="mount_height_m"):
            camera.row_of_ground_range(5.0, bad_mount)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"width_px": 0}, "width_px"),
        ({"width_px": -3}, "width_px"),
        ({"width_px": 64.0}, "width_px"),
        ({"width_px": True}, "width_px"),
        ({"height_px": 0}, "height_px"),
        ({"fx_px": 0.0}, "fx_px"),
        ({"fx_px": -100.0}, "fx_px"),
        ({"fx_px": math.nan}, "fx_px"),
        ({"fx_px": math.inf}, "fx_px"),
        ({"cx_px": math.nan}, "cx_px"),
        ({"cy_px": math.inf}, "cy_px"),
    ],
)
def test_validation(kwargs, field):
    args = {"width_px": 64, "height_px": 48, "fx_px": 50.0, "cx_px": 32.0, "cy_px": 24.0}
    args.update(kwargs)
    with pytest.raises(ValueError, match=field):
        PinholeCamera(**args)


@pytest.mark.parametrize("hfov_deg", [0.0, 180.0, -10.0, 200.0, math.nan])
def test_from_hfov_validation(hfov_deg):
    with pytest.raises(ValueError, match="hfov_deg"):
        PinholeCamera.from_hfov(64, 48, hfov_deg)


def test_camera_is_frozen_and_normalises_numpy_sizes(camera):
    with pytest.raises(AttributeError):
        camera.fx_px = 1.0  # type: ignore[misc]
    cam = PinholeCamera(np.int64(64), np.int32(48), np.float32(50.0), 32, 24)
    assert type(cam.width_px) is int and type(cam.fx_px) is float

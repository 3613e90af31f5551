"""The collision-course test on objects whose answers follow from the geometry by hand."""

from __future__ import annotations

import numpy as np
import pytest

from isp_studio.isp.camera import PinholeCamera
from isp_studio.isp.course import band_centroids, bearing_rate, miss_ratio, on_collision_course


def test_centroid_and_half_width_of_a_run():
    camera = PinholeCamera.from_hfov(20, 4, 90.0)  # fx = 10, cx = 10
    band = np.zeros((2, 20), dtype=np.uint16)
    band[:, 2:6] = 3  # columns 2..5: centre 3.5, width 4
    u, a = band_centroids(band, labels=4, camera=camera)
    assert u[3] == pytest.approx((10 - (3.5 + 0.5)) / 10)
    assert a[3] == pytest.approx(4 / 20)
    assert np.isnan(u[1]) and np.isnan(u[0])


def test_bearing_rate_is_the_slope_and_crosses_the_seam():
    dt = 0.1
    line = 0.02 * np.arange(5)[:, None]  # 0.2 rad/s
    assert bearing_rate(line, dt)[0] == pytest.approx(0.2)
    seam = np.angle(np.exp(1j * (np.pi - 0.01 + 0.01 * np.arange(5))))[:, None]
    assert bearing_rate(seam, dt)[0] == pytest.approx(0.1)
    gap = np.array([[0.0], [np.nan], [0.04]])
    assert bearing_rate(gap, dt)[0] == pytest.approx(0.2)
    assert np.isnan(bearing_rate(np.array([[0.0], [np.nan]]), dt)[0])


@pytest.mark.parametrize(
    ("lateral_m", "lateral_speed_mps", "expected"),
    [
        (1.0, 0.0, 1.0 / 0.3),  # static, 1 m beside the path: passes 3.3 half-widths off
        (2.0, -1.0, 0.0),  # crossing: reaches the path exactly at contact
        (0.0, 0.0, 0.0),  # straight ahead
    ],
)
def test_miss_ratio_predicts_the_offset_at_contact(lateral_m, lateral_speed_mps, expected):
    # Depth 8 m closing at 4 m/s: τ = 2 s. An object of radius 0.3 m.
    depth_m, closing_mps, radius_m, tau = 8.0, 4.0, 0.3, 2.0
    u = lateral_m / depth_m
    # d/dt (L/Z) = (L̇·Z − L·Ż)/Z², Ż = −closing; then φ̇ = u̇/(1 + u²).
    u_dot = (lateral_speed_mps * depth_m + lateral_m * closing_mps) / depth_m**2
    phi_dot = u_dot / (1 + u * u)
    m = miss_ratio(np.array([tau]), np.array([u]), np.array([radius_m / depth_m]),
                   np.array([phi_dot]))
    assert m[0] == pytest.approx(expected, abs=1e-12)


def test_only_approaching_objects_that_move_into_the_path_are_on_course():
    # A crosser (m = 0 at u = 0.25), a static object beside the path (m = u/a = 3.3), one
    # straight ahead (u = 0: left to the field), and one blocked (τ = 0: no estimate).
    tau = np.array([2.0, 2.0, 2.0, 0.0])
    u = np.array([0.25, 0.125, 0.0, 0.25])
    a = np.array([0.0375, 0.0375, 0.0375, 0.0375])
    rate = np.array([0.0, 0.125 / 2.0 / (1 + 0.125**2), 0.0, np.nan])
    assert on_collision_course(tau, u, a, rate, margin=2.0).tolist() == [
        True, False, False, False]
    assert not on_collision_course(tau, u, a, rate, margin=0.0).any()

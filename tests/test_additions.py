"""The additions to the report's Algorithms 1 and 2, each on tiny cases worked out by hand.

Hazard margins (`control.Hazards`, `control_set(hazards=...)`, `guards.collision_course`,
the snapping of their ends `guards.snapped`), the collision-course weight and its
acceleration cap on the chosen command (`course.course_weight`, `guards.course_accel_cap`,
their wiring in `run_pipeline`) and the edge memory (`guards.edge_memory`,
`guards.block_sides`). Every expected value below is derived in the comments from the rule
in the docstring, never copied from a run. Each test says which rule it pins and how breaking
that rule would make it fail.

`tests/test_control.py` already covers `widen_hazards` on its own (painting, weights, the dense
equivalence) and `tests/test_course.py` the miss ratio of three geometric cases; here the same
rules are exercised where the pipeline uses them, with the parts those files leave out.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from isp_studio.isp.camera import PinholeCamera
from isp_studio.isp.control import Hazards, control_set, sd_control
from isp_studio.isp.course import (
    BRAKING_SHARE_RAMP,
    band_centroids,
    bearing_rate,
    braking_share,
    closest_approach_ratio,
    course_weight,
    ego_share,
    miss_ratio,
    on_collision_course,
    size_ratio,
)
from isp_studio.isp.frame import Frame
from isp_studio.isp.guards import (
    COLUMN_SNAP_PX,
    EDGE_HOLD_END_S,
    EDGE_HOLD_FULL_SPEED_MPS,
    EDGE_HOLD_MIN_RATE,
    EDGE_MEMORY_FULL_TAU_S,
    EDGE_MEMORY_TAU_S,
    block_sides,
    collision_course,
    course_accel_cap,
    edge_hold_rate,
    edge_memory,
    edge_reach,
    side_memory,
    snapped,
    tau_for_course,
)
from isp_studio.isp.params import Params
from isp_studio.isp.pipeline import PipelineState, estimate_tau, initial_state, run_pipeline
from isp_studio.isp.tau import measure_label_runs, measure_label_scales
from isp_studio.isp.transforms import ShapeParams, soft_constraint

NEG = -np.inf
# Γ_u centred on 0 with α = β = 1: C_s(u) = -1 + 2/(1 + e^-u) = tanh(u/2).
ACCEL = ShapeParams(translation=0.0, range_min=-1.0, range_max=1.0, alpha=1.0, beta=1.0)
# An asymmetric Γ_u, so that "full brake" is a_min = -0.7 and not a hard-coded -1.
ASYM = ShapeParams(translation=0.0, range_min=-0.7, range_max=0.6, alpha=1.0, beta=1.0)
DT_S = 0.1


def cs(u: float) -> float:
    """C_s(u) of ACCEL by hand."""
    return math.tanh(u / 2.0)


def label_image(width: int, height: int, cols: range, rows: range, label: int = 1) -> np.ndarray:
    labels = np.zeros((height, width), dtype=np.uint16)
    labels[rows.start : rows.stop, cols.start : cols.stop] = label
    return labels


def frame_of(labels: np.ndarray, **kwargs) -> Frame:
    depth = np.where(labels > 0, 5.0, np.inf).astype(np.float32)
    return Frame(labels=labels, depth_m=depth, t_s=0.0, dt_s=kwargs.pop("dt_s", DT_S), **kwargs)


def course_of(
    labels: np.ndarray,
    potential: np.ndarray,
    rate: np.ndarray,
    params: Params,
    *,
    band: slice,
    tau: np.ndarray | None = None,
    state: PipelineState | None = None,
    runs: bool = False,
    heading_rad: float = 0.0,
):
    """`collision_course` on one label image, as `run_pipeline` calls it."""
    size = potential.shape[0]
    scales, label_runs = measure_label_runs(labels, max_label=size - 1)
    height, width = labels.shape
    camera = PinholeCamera.from_hfov(width, height, 90.0)
    band_labels = label_runs.band(band) if runs else labels[band]
    return collision_course(
        band_labels,
        np.full(size, np.inf) if tau is None else tau,
        initial_state(labels=size) if state is None else state,
        params,
        camera=camera,
        frame=frame_of(labels, heading_rad=heading_rad),
        scales=scales,
        potential=potential,
        rate=rate,
    )


# 1. Hazard margins -----------------------------------------------------------------------------


class TestHazardMargins:
    def test_a_hazard_paints_exactly_its_columns_with_its_own_rate(self):
        # Rule (control_set + widen_hazards): hazard h covers the integer columns
        # ceil(first_col)..floor(last_col) and paints them with min(profile, p_h), taking the
        # rate of whichever value was taken, so u = k_p·p + k_d·ṗ uses a paired (p, ṗ).
        # first_col = 1.5, last_col = 3.2 → columns 2 and 3 (a round() or an inclusive 1.5
        # would also paint column 1; a missing floor would paint column 4 as well).
        band = np.array([[0.0, 0.0, 0.0, -5.0, 0.0, 0.0]])
        band_rate = np.array([[0.0, 0.0, 0.0, -1.0, 0.0, 0.0]])
        hazards = Hazards(
            potential=np.array([-2.0]),
            rate=np.array([0.5]),
            first_col=np.array([1.5]),
            last_col=np.array([3.2]),
        )
        cset = control_set(band, band_rate, k_p=1.0, k_d=2.0, accel_shape=ACCEL, hazards=hazards)
        # Column 2 takes the hazard (-2 < 0) with its rate 0.5; column 3 keeps its own -5
        # (lower than -2) with its own rate -1.
        assert cset.band_potential.tolist() == [0.0, 0.0, -2.0, -5.0, 0.0, 0.0]
        assert cset.band_rate.tolist() == [0.0, 0.0, 0.5, -1.0, 0.0, 0.0]
        assert cset.eroded_potential.tolist() == cset.band_potential.tolist()
        # u = -2 + 2·0.5 = -1 in column 2, -5 + 2·(-1) = -7 in column 3, 0 elsewhere. A rate
        # left unpaired (0 in column 2) would give tanh(-1) there instead of tanh(-0.5).
        expected = [0.0, 0.0, cs(-1.0), cs(-7.0), 0.0, 0.0]
        assert cset.a_max == pytest.approx(expected, abs=1e-12)

    def test_a_minus_inf_hazard_makes_its_columns_full_brake_with_rate_zero(self):
        # Rule: a -inf hazard paints -inf (a hard constraint) with rate 0, whatever rate it
        # carries, and a -inf column allows only a_min. Columns 1..2 (first 0.9, last 2.0).
        hazards = Hazards(
            potential=np.array([NEG]),
            rate=np.array([3.0]),
            first_col=np.array([0.9]),
            last_col=np.array([2.0]),
        )
        cset = control_set(
            np.zeros((1, 5)),
            np.zeros((1, 5)),
            k_p=1.0,
            k_d=1.0,
            accel_shape=ASYM,
            hazards=hazards,
        )
        assert cset.band_potential.tolist() == [0.0, NEG, NEG, 0.0, 0.0]
        assert cset.band_rate.tolist() == [0.0, 0.0, 0.0, 0.0, 0.0]
        # ASYM: c_mid = -0.05, so C_s(0) = -0.7 + 1.3/(1 + e^-0.05): z = -(0 - c_mid) = -0.05.
        free = -0.7 + 1.3 / (1.0 + math.exp(-1.0 * (0.0 - 0.0 - (-0.05))))
        assert cset.a_max == pytest.approx([free, -0.7, -0.7, free, free], abs=1e-12)

    def test_hazards_are_widened_before_the_erosion(self):
        # Rule (control_set docstring): the hazards are painted *before* the erosion w_θ, so
        # the erosion widens the painted hazard too. Hazard on columns 2..3, erosion 3
        # columns (k = 1): -inf on columns 1..4. Painting after the erosion would leave -inf
        # on 2..3 only.
        hazards = Hazards(np.array([NEG]), np.array([0.0]), np.array([2.0]), np.array([3.0]))
        cset = control_set(
            np.zeros((1, 7)),
            np.zeros((1, 7)),
            k_p=1.0,
            k_d=0.0,
            accel_shape=ACCEL,
            erosion_width_px=3,
            hazards=hazards,
        )
        assert np.isneginf(cset.band_potential).tolist() == [c in (2, 3) for c in range(7)]
        assert np.isneginf(cset.eroded_potential).tolist() == [1 <= c <= 4 for c in range(7)]

    # Label 1 on columns 3..4 of an 8x4 image, seen in band row 2. band_centroids gives its
    # centre column 3.5 and its width 2 px, so collision_course's hazard spans
    # first_col = 3.5 - 1 + 0.5 - m = 3 - m and last_col = 3.5 + 1 - 0.5 + m = 4 + m, with
    # m = margin_height_frac·(image height of the label). Covered: ceil(3 - m)..floor(4 + m).
    @pytest.mark.parametrize(
        ("rows", "frac", "covered"),
        [
            (range(1, 3), 0.4, range(3, 5)),  # h = 2, m = 0.8: [2.2, 4.8] → 3..4 (no widening)
            (range(1, 3), 0.6, range(2, 6)),  # h = 2, m = 1.2: [1.8, 5.2] → 2..5
            (range(1, 3), 1.1, range(1, 7)),  # h = 2, m = 2.2: [0.8, 6.2] → 1..6
            (range(0, 4), 0.4, range(2, 6)),  # h = 4, m = 1.6: [1.4, 5.6] → 2..5
            (range(0, 4), 0.6, range(1, 7)),  # h = 4, m = 2.4: [0.6, 6.4] → 1..6
        ],
    )
    @pytest.mark.parametrize("runs", [False, True], ids=["pixels", "runs"])
    def test_margin_is_the_fraction_of_the_objects_image_height(self, rows, frac, covered, runs):
        # Rule (collision_course): an object's hazard is its band columns widened on both
        # sides by margin_height_frac × its image height (not its width: both objects are 2
        # px wide, yet h = 4 widens twice as much as h = 2). The hazard carries the object's
        # own (p, ṗ), so the painted columns are paired with its rate.
        labels = label_image(8, 4, range(3, 5), rows)
        potential = np.array([0.0, -3.0])
        rate = np.array([0.0, 0.25])
        params = Params().replace("control.margin_height_frac", frac)
        _, hazards, _ = course_of(labels, potential, rate, params, band=slice(2, 3), runs=runs)
        assert hazards is not None
        margin = frac * len(rows)
        assert hazards.first_col == pytest.approx([3.0 - margin], abs=1e-9)
        assert hazards.last_col == pytest.approx([4.0 + margin], abs=1e-9)
        assert hazards.potential.tolist() == [-3.0]
        assert hazards.rate.tolist() == [0.25]
        # The band as the pipeline gathers it: the label's own columns already hold its C_h.
        band_labels = labels[2:3]
        cset = control_set(
            potential[band_labels],
            rate[band_labels],
            k_p=1.0,
            k_d=2.0,
            accel_shape=ACCEL,
            hazards=hazards,
        )
        inside = [c in covered for c in range(8)]
        assert cset.band_potential.tolist() == [-3.0 if i else 0.0 for i in inside]
        assert cset.band_rate.tolist() == [0.25 if i else 0.0 for i in inside]
        # u = -3 + 2·0.25 = -2.5 on the hazard, 0 beside it.
        assert cset.a_max == pytest.approx([cs(-2.5) if i else 0.0 for i in inside], abs=1e-12)

    def test_a_hard_constrained_object_is_minus_inf_over_its_widened_columns(self):
        # Rule: the hazard of an object inside the hard range is -inf over its whole widened
        # span (rate 0, even if a rate is passed), and those columns allow only a_min.
        # Label 1 on columns 3..4, h = 2, frac 0.6: columns 2..5 (see above).
        labels = label_image(8, 4, range(3, 5), range(1, 3))
        potential = np.array([0.0, NEG])
        rate = np.array([0.0, 0.7])
        params = Params().replace("control.margin_height_frac", 0.6)
        _, hazards, _ = course_of(labels, potential, rate, params, band=slice(2, 3))
        band_labels = labels[2:3]
        cset = control_set(
            potential[band_labels],
            np.zeros((1, 8)),
            k_p=1.0,
            k_d=1.0,
            accel_shape=ASYM,
            hazards=hazards,
        )
        inside = [2 <= c <= 5 for c in range(8)]
        assert np.isneginf(cset.band_potential).tolist() == inside
        assert cset.band_rate.tolist() == [0.0] * 8
        assert [a == -0.7 for a in cset.a_max] == inside

    def test_only_objects_in_the_band_with_a_negative_potential_are_hazards(self):
        # Rule: "each object in the band with a negative potential is a hazard"; margin 0 is
        # off. Label 1 (p = -3) is in band row 2; label 2 (p = -3) only in row 0; label 3 is
        # in the band but free (p = 0, e.g. τ = +inf).
        labels = np.zeros((4, 8), dtype=np.uint16)
        labels[1:3, 0:2] = 1
        labels[0:1, 3:5] = 2
        labels[1:3, 6:8] = 3
        potential = np.array([0.0, -3.0, -3.0, 0.0])
        rate = np.array([0.0, 0.1, 0.2, 0.3])
        params = Params().replace("control.margin_height_frac", 0.5)
        _, hazards, _ = course_of(labels, potential, rate, params, band=slice(2, 3))
        assert hazards is not None
        # Only label 1 (rate 0.1): columns 0..1 widened by 0.5·2 = 1 → [-1, 2].
        assert hazards.rate.tolist() == [0.1]
        assert hazards.first_col == pytest.approx([-1.0], abs=1e-9)
        assert hazards.last_col == pytest.approx([2.0], abs=1e-9)
        off = Params().replace("control.margin_height_frac", 0.0)
        assert course_of(labels, potential, rate, off, band=slice(2, 3))[1] is None

    def test_ends_within_the_snap_of_a_whole_column_are_that_column(self):
        # Rule (snapped): a value within COLUMN_SNAP_PX = 1e-6 px of a whole number is set
        # to it; anything farther keeps its bits. Clear of the 1e-6 boundary on both sides.
        assert COLUMN_SNAP_PX == 1e-6
        near = np.array(
            [2.9999999999999996, 3.0000000000000004, 3.0 + 5e-7, 3.0 - 5e-7, -1.0 - 4e-16]
        )
        assert snapped(near).tolist() == [3.0, 3.0, 3.0, 3.0, -1.0]
        far = np.array([3.0 + 2e-6, 3.0 - 2e-6, 2.5, 0.1, -0.75, 7.0])
        assert snapped(far).tobytes() == far.tobytes()

    @pytest.mark.parametrize("runs", [False, True], ids=["pixels", "runs"])
    def test_a_whole_numbered_end_paints_its_column(self, runs):
        # Rule (collision_course): the hazard ends are snapped. Label 1 on columns 0..2 (3 px,
        # centre 1.5) of an 8x4 image, rows 1..2 (h = 2), frac 0.5: margin 1, so the span is
        # [0 − 1, 2 + 1] = [-1, 3], covering columns 0..3. Rebuilt from the rounded centroid and
        # the width sqrt(12·var + 1), the unsnapped last end is a few ulps below 3, and floor
        # would drop column 3 (painting 0..2 only).
        labels = label_image(8, 4, range(0, 3), range(1, 3))
        potential = np.array([0.0, -3.0])
        rate = np.array([0.0, 0.0])
        params = Params().replace("control.margin_height_frac", 0.5)
        _, hazards, _ = course_of(labels, potential, rate, params, band=slice(2, 3), runs=runs)
        assert hazards is not None
        assert hazards.first_col.tolist() == [-1.0]
        assert hazards.last_col.tolist() == [3.0]
        band_labels = labels[2:3]
        cset = control_set(
            potential[band_labels],
            rate[band_labels],
            k_p=1.0,
            k_d=0.0,
            accel_shape=ACCEL,
            hazards=hazards,
        )
        assert cset.band_potential.tolist() == [-3.0] * 4 + [0.0] * 4


_POTENTIALS = st.one_of(st.just(NEG), st.floats(-50.0, 0.0, width=32))
_ENDS = st.floats(-3.0, 15.0)


@settings(max_examples=80, deadline=None)
@given(
    data=st.data(),
    rows=st.integers(1, 3),
    width=st.integers(2, 12),
    count=st.integers(1, 4),
    erosion=st.sampled_from([1, 3, 5]),
    dtype=st.sampled_from([np.float32, np.float64]),
)
def test_widening_never_raises_a_potential_or_the_allowed_acceleration(
    data, rows, width, count, erosion, dtype
):
    # Rule: widening paints min(profile, hazard), so with k_d = 0 (every shipped preset)
    # no column's potential, eroded potential or a_max rises. A widen that overwrote with
    # the hazard instead of taking the min would raise columns lower than the hazard.
    band = data.draw(hnp.arrays(dtype, (rows, width), elements=_POTENTIALS))
    band_rate = data.draw(hnp.arrays(dtype, (rows, width), elements=st.floats(-5.0, 5.0, width=32)))
    hazards = Hazards(
        potential=data.draw(hnp.arrays(np.float64, count, elements=_POTENTIALS)),
        rate=data.draw(hnp.arrays(np.float64, count, elements=st.floats(-5.0, 5.0))),
        first_col=data.draw(hnp.arrays(np.float64, count, elements=_ENDS)),
        last_col=data.draw(hnp.arrays(np.float64, count, elements=_ENDS)),
    )
    weights = data.draw(
        st.one_of(st.none(), hnp.arrays(np.float64, width, elements=st.floats(0.5, 1.0)))
    )
    kwargs = {
        "k_p": 1.0,
        "k_d": 0.0,
        "accel_shape": ACCEL,
        "erosion_width_px": erosion,
        "column_weights": weights,
    }
    plain = control_set(band, band_rate, **kwargs)
    widened = control_set(band, band_rate, hazards=hazards, **kwargs)
    assert np.all(widened.band_potential <= plain.band_potential)
    assert np.all(widened.eroded_potential <= plain.eroded_potential)
    assert np.all(widened.a_max <= plain.a_max)


@settings(max_examples=60, deadline=None)
@given(
    first=st.integers(0, 15),
    length=st.integers(1, 16),
    top=st.integers(0, 4),
    bottom=st.integers(4, 7),
    fracs=st.lists(st.floats(0.0, 5.0), min_size=2, max_size=2).map(sorted),
    p=_POTENTIALS.filter(lambda v: v < 0),
)
def test_a_wider_margin_never_allows_more_acceleration(first, length, top, bottom, fracs, p):
    # Rule: the margin only adds columns to an object's hazard, so a larger
    # margin_height_frac paints a superset of columns and (k_d = 0) never raises a_max.
    # A margin that shrank the span, or a sign error on one side, would break the superset.
    cols = range(first, min(first + length, 16))
    labels = label_image(16, 8, cols, range(top, bottom + 1))
    potential, rate = np.array([0.0, p]), np.array([0.0, 0.0])
    band_labels = labels[4:5]  # the default band of an 8-row image
    a_max, painted = [], []
    for frac in fracs:
        params = Params().replace("control.margin_height_frac", frac)
        _, hazards, _ = course_of(labels, potential, rate, params, band=slice(4, 5))
        cset = control_set(
            potential[band_labels],
            rate[band_labels],
            k_p=1.0,
            k_d=0.0,
            accel_shape=ACCEL,
            hazards=hazards,
        )
        a_max.append(cset.a_max)
        painted.append(cset.band_potential == p)
    assert np.all(a_max[1] <= a_max[0])
    assert np.all(painted[1] >= painted[0])  # the narrower span is inside the wider one
    assert np.all(painted[0][cols.start : cols.stop])  # the object's own columns, always


# 2. The collision-course test and its cap ------------------------------------------------------

# Label 1 on columns 0..1 of an 8-column band, camera fx = 4, cx = 4: its centre column is 0.5,
# the continuous coordinate 1.0, so u = (4 - 1)/4 = 0.75 and its width is 2 px, a = 2/(2·4) =
# 0.25. Its offset in its own half-widths is u/a = 3. With τ = 2 s the miss ratio is
# m = τ·(1 + u²)·φ̇/a = 2·1.5625·φ̇/0.25 = 12.5·φ̇.
CAMERA_8 = PinholeCamera.from_hfov(8, 4, 90.0)
U, A, TAU, M_PER_RATE = 0.75, 0.25, 2.0, 12.5


def closest(m: float) -> float:
    """The closest approach c = m/√(1 + (A·m − U)²) of the left object whose miss is m."""
    return m / math.sqrt(1.0 + (A * m - U) ** 2)


#: The inward drift of the tests below (φ̇ = -0.12 rad/s): m = -1.5, c = -1.5/√(1 + 1.125²).
INWARD = closest(-1.5)


def left_object_band() -> np.ndarray:
    band = np.zeros((1, 8), dtype=np.uint16)
    band[0, 0:2] = 1
    return band


def current_rate_by_hand(stabilised: list[float], tau_s: float) -> float:
    """`current_bearing_rate` of one label by hand, from its bearings relative to the current
    heading (oldest first, one per DT_S): q_j = tan θ_j·(1 + age_j/τ), the textbook
    least-squares slope q̇ of q over time, u̇ = q̇ + u/τ with u = tan θ_now, φ̇ = u̇/(1 + u²)."""
    n = len(stabilised)
    ages = [(n - 1 - j) * DT_S for j in range(n)]
    q = [math.tan(theta) * (1.0 + age / tau_s) for theta, age in zip(stabilised, ages, strict=True)]
    t = [-age for age in ages]
    t_mean, q_mean = sum(t) / n, sum(q) / n
    q_dot = sum((ti - t_mean) * (qi - q_mean) for ti, qi in zip(t, q, strict=True)) / sum(
        (ti - t_mean) ** 2 for ti in t
    )
    u = math.tan(stabilised[-1])
    return (q_dot + u / tau_s) / (1.0 + u * u)


#: The ego turning at -0.12 rad/s past the left object, whose image stays put for 5 frames
#: (the pipeline cases below): relative to the current heading its bearing was
#: atan(U) + 0.12·age. A fixed image under a steady turn is not a constant relative velocity,
#: and the lag-free rate reads it as an object turning inward faster and faster: φ̇ = -0.149
#: (the plain slope -0.12), m = 12.5·φ̇ = -1.868, c = -1.186, and with margin 1.0 (band
#: [0.75, 1.25]) the weight (1.25 + c)/0.5 = 0.128.
TURN_RATE = current_rate_by_hand([math.atan(U) + 0.12 * (4 - j) * DT_S for j in range(5)], TAU)
TURN_WEIGHT = (1.25 + closest(M_PER_RATE * TURN_RATE)) / 0.5


def history_of(rate_rad_s: float, frames: int = 5) -> np.ndarray:
    """(frames, 2) bearing history of label 1 moving at `rate_rad_s` (label 0 absent)."""
    t = (np.arange(frames) - (frames - 1)) * DT_S
    history = np.full((frames, 2), np.nan)
    history[:, 1] = math.atan(U) + rate_rad_s * t
    return history


class TestCollisionCourse:
    def test_band_centroid_of_the_left_object(self):
        # Rule (band_centroids): u = tan(bearing) of the centre, a = width / (2 fx).
        u, a = band_centroids(left_object_band(), labels=2, camera=CAMERA_8)
        assert u[1] == pytest.approx(U, abs=1e-12)
        assert a[1] == pytest.approx(A, abs=1e-12)

    def test_band_width_is_the_second_moment_extent_of_a_ragged_label(self):
        # Rule: width = sqrt(12·var + 1) of the label's band columns (exact only for a solid
        # run). Columns {2, 3, 4, 5} in row 0 and {3, 4} in row 1: mean 3.5, var =
        # (4·0.25 + 2·2.25)/6 = 5.5/6, width = sqrt(11 + 1) = sqrt(12) (the bounding extent
        # would be 4, the mean run length 3).
        band = np.zeros((2, 8), dtype=np.uint16)
        band[0, 2:6] = 1
        band[1, 3:5] = 1
        u, a = band_centroids(band, labels=2, camera=CAMERA_8)
        assert a[1] == pytest.approx(math.sqrt(12.0) / 8.0, abs=1e-12)
        assert u[1] == pytest.approx((4.0 - 4.0) / 4.0, abs=1e-12)

    @pytest.mark.parametrize(
        ("rate_rad_s", "miss", "weight"),
        [
            (0.0, 0.0, 1.0),  # constant bearing: it reaches the path exactly at contact
            (-0.12, -1.5, 1.0),  # drifts inwards, 1.5 half-widths right of centre at contact
            # |m| = 2.2 = margin, but its path comes within |c| = 1.34 (weight 0.5 from m)
            (-0.176, -2.2, 1.0),
            (0.24, 3.0, 0.0),  # u̇ = u/τ: a static object beside the path, c = m = u/a
            (0.4, 5.0, 0.0),  # drifts outwards fast: c = 5/√(1 + 0.5²) = 4.47
            # drifts inwards fast: crosses ahead, 5 half-widths right at contact, but within
            # |c| = 5/√(1 + 2²) = √5 on the way: inside the band
            (-0.4, -5.0, (2.75 - 5**0.5) / 1.1),
        ],
    )
    def test_miss_at_contact_from_the_bearing_history(self, rate_rad_s, miss, weight):
        # Rules (course): φ̇ is the least-squares slope of the bearing history, the miss ratio
        # m = τ·(1 + u²)·φ̇/a, the closest approach c = m/√(1 + (a·m − u)²), and the course
        # weight is 1 for |c| <= 0.75·margin, 0 for |c| >= 1.25·margin, linear between; on
        # course iff the weight is > 0. Margin 2.2: the band is [1.65, 2.75], clear of every
        # row's |c|. The object is 3 half-widths off the path now (u/a = 3 > margin): that no
        # longer matters either way.
        # A miss ratio without the (1 + u²) factor would give 8·φ̇ (-0.96, not -1.5, and 3.2,
        # not 5); a weight of the miss itself would give 0.5 and 0 in the rows of m = -2.2
        # and -5; a weight of the signed c would put the fast inward drift at weight 1.
        u, a = band_centroids(left_object_band(), labels=2, camera=CAMERA_8)
        rate = bearing_rate(history_of(rate_rad_s), DT_S)
        assert rate[1] == pytest.approx(rate_rad_s, abs=1e-12)
        assert np.isnan(rate[0])
        tau = np.array([np.inf, TAU])
        assert miss_ratio(tau, u, a, rate)[1] == pytest.approx(miss, abs=1e-9)
        assert miss == pytest.approx(M_PER_RATE * rate_rad_s)
        c = closest_approach_ratio(tau, u, a, rate)
        assert c[1] == pytest.approx(closest(miss), abs=1e-9)
        got = course_weight(tau, u, a, rate, margin=2.2)
        assert got[0] == 0.0
        assert got[1] == pytest.approx(weight, abs=1e-9)
        assert on_collision_course(tau, u, a, rate, margin=2.2).tolist() == [False, weight > 0]

    @pytest.mark.parametrize(
        ("margin", "weight"),
        [
            (1.4, 1.0),  # band [1.05, 1.75]: |c| = 0.997 below it
            (1.0, (1.25 + INWARD) / 0.5),  # band [0.75, 1.25]: 0.507
            (0.9, (1.125 + INWARD) / 0.45),  # band [0.675, 1.125]: 0.285
            (0.7, 0.0),  # band [0.525, 0.875]: |c| beyond it
        ],
    )
    def test_the_weight_across_the_soft_band_of_the_margin(self, margin, weight):
        # Rule (course_weight): w = clip((1.25·margin − |c|)/(0.5·margin), 0, 1), here for the
        # inward drift (m = -1.5, c = INWARD = -0.997) on both sides of and inside the band,
        # none at a boundary. A hard |c| < margin test would give 1 at margin 1.0 and 0.9.
        u, a = band_centroids(left_object_band(), labels=2, camera=CAMERA_8)
        tau = np.array([np.inf, TAU])
        inward = bearing_rate(history_of(-0.12), DT_S)  # m = -1.5, c = INWARD
        got = course_weight(tau, u, a, inward, margin=margin)
        assert got[1] == pytest.approx(weight, abs=1e-9)
        assert on_collision_course(tau, u, a, inward, margin=margin)[1] == (weight > 0)

    @pytest.mark.parametrize("margin", [2.9, 3.1, 6.0])
    def test_an_object_already_in_the_path_counts(self, margin):
        # Rule: the old "outside the path now" condition (|u/a| >= margin) is gone. The object
        # is u/a = 3 half-widths off; on a constant bearing (m = 0) its weight is 1 for any
        # margin > 0, including margins above 3 (3.1, 6), which the old rule left to the field.
        u, a = band_centroids(left_object_band(), labels=2, camera=CAMERA_8)
        tau = np.array([np.inf, TAU])
        steady = bearing_rate(history_of(0.0), DT_S)  # m = 0
        assert course_weight(tau, u, a, steady, margin=margin).tolist() == [0.0, 1.0]
        assert on_collision_course(tau, u, a, steady, margin=margin)[1]

    @pytest.mark.parametrize("tau_s", [-2.0, np.inf, np.nan])
    def test_only_approaching_objects_are_on_course(self, tau_s):
        # Rule: only 0 < τ < inf gets a miss ratio. A receding object (τ < 0) on a constant
        # bearing would have m = 0 under the formula alone, and be braked for.
        u, a = band_centroids(left_object_band(), labels=2, camera=CAMERA_8)
        steady = bearing_rate(history_of(0.0), DT_S)
        tau = np.array([np.inf, tau_s])
        assert course_weight(tau, u, a, steady, margin=2.0).tolist() == [0.0, 0.0]
        assert not on_collision_course(tau, u, a, steady, margin=2.0)[1]

    def test_an_object_absent_now_has_no_rate_and_is_not_on_course(self):
        # Rule (bearing_rate): NaN where the newest sample is missing, even with a history.
        history = history_of(0.0)
        history[-1, 1] = np.nan
        rate = bearing_rate(history, DT_S)
        assert np.isnan(rate[1])
        u, a = band_centroids(left_object_band(), labels=2, camera=CAMERA_8)
        tau = np.array([np.inf, TAU])
        assert course_weight(tau, u, a, rate, margin=2.0).tolist() == [0.0, 0.0]
        assert not on_collision_course(tau, u, a, rate, margin=2.0)[1]

    @pytest.mark.parametrize(
        ("turn_rad_s", "margin", "weight"),
        [(0.0, 2.0, 1.0), (0.4, 2.0, 0.0), (-0.12, 1.0, TURN_WEIGHT)],
    )
    def test_the_pipeline_takes_the_egos_rotation_out_of_the_bearing(
        self, turn_rad_s, margin, weight
    ):
        # Rule (collision_course): the bearing fitted is atan(u) + heading, heading-
        # stabilised, and the result is the course weight of each label. The object stays on
        # columns 0..1 while the ego turns at ω: in the stabilised frame its bearing moves at
        # ω. ω = 0: constant bearing, m = 0 (w = 1); ω = 0.4: m > 5 (passes, w = 0); ω = -0.12:
        # TURN_WEIGHT = 0.128, inside margin 1.0's band (`current_rate_by_hand`). A pipeline
        # that fitted the image bearing alone would see a constant bearing and give w = 1 in
        # every row; one that subtracted the heading would store atan(u) - heading; one with
        # the plain slope of the bearings (lagging) would give 0.507. The ego's radius
        # 0.85 m makes it as wide as the object (size_ratio = (0.85/1.7)·(2/4)/0.25 = 1), so
        # the threshold is the margin itself.
        labels = label_image(8, 4, range(0, 2), range(1, 3))
        potential, rate = np.array([0.0, -3.0]), np.array([0.0, 0.0])
        tau = np.array([np.inf, TAU])
        params = Params().replace("control.course_margin", margin)
        params = params.replace("vehicle.radius_m", 0.85)
        state = initial_state(labels=2)
        for k in range(5):
            heading = turn_rad_s * k * DT_S
            got, _, state = course_of(
                labels,
                potential,
                rate,
                params,
                band=slice(2, 3),
                tau=tau,
                state=state,
                heading_rad=heading,
            )
            assert state.bearing_history[-1, 1] == pytest.approx(math.atan(U) + heading)
        assert got[0] == 0.0
        assert got[1] == pytest.approx(weight, abs=1e-9)


#: The acceleration shape the hand values below are computed with (t = -6, α = 0.8; the rest
#: the defaults), stated here so that re-tuning the defaults leaves them true.
SHAPE_PARAMS = (
    Params()
    .replace("control.accel_shape.translation", -6.0)
    .replace("control.accel_shape.alpha", 0.8)
)


def cap_params(**leaves) -> Params:
    params = SHAPE_PARAMS
    for path, value in leaves.items():
        params = params.replace(path.replace("__", "."), value)
    return params


def course_cap(potential, rate, weight, params: Params) -> float:
    """`course_accel_cap` on lists."""
    return course_accel_cap(
        np.array(potential, dtype=np.float64),
        np.array(rate, dtype=np.float64),
        np.array(weight, dtype=np.float64),
        params,
    )


# tanh(0.4(u + 6)) = C_s(u) of SHAPE_PARAMS' Γ_u (see below) at u = -5 and u = -9.5.
T_A, T_B = math.tanh(0.4), math.tanh(-1.4)


class TestCourseAccelCap:
    @pytest.mark.parametrize(
        ("shape", "lo", "hi"),
        [
            ({}, -1.0, 1.0),
            (
                {"control__accel_shape__range_min": -0.5, "control__accel_shape__range_max": 0.8},
                -0.5,
                0.8,
            ),
        ],
    )
    def test_hard_caps_nothing_until_a_hazard_is_minus_inf(self, shape, lo, hi):
        # Rule (course_cap "hard"): per object c = a_hi for a finite potential, a_min for -inf,
        # blended by its weight, a_hi − w·(a_hi − c), and the min over the objects. A finite
        # potential caps nothing (a_hi) at any weight; a -inf one at w = 1 gives full brake
        # (a_min), at w = 0.5 the midpoint (a_hi + a_min)/2 (0 for [-1, 1], 0.15 for
        # [-0.5, 0.8]) and at w = 0 nothing. Both ends are Γ_u's, not ±1.
        params = cap_params(control__course_cap="hard", **shape)
        assert course_cap([-40.0, -0.5], [3.0, -3.0], [1.0, 1.0], params) == hi
        assert course_cap([-40.0, -0.5], [3.0, -3.0], [0.3, 1.0], params) == hi
        assert course_cap([-0.5, NEG], [0.0, 0.0], [1.0, 1.0], params) == lo
        half = course_cap([-0.5, NEG], [0.0, 0.0], [1.0, 0.5], params)
        assert half == pytest.approx(0.5 * (hi + lo), abs=1e-12)
        assert course_cap([-0.5, NEG], [0.0, 0.0], [1.0, 0.0], params) == hi

    @pytest.mark.parametrize("cap", ["hard", "all"])
    def test_no_objects_is_no_cap(self, cap):
        # Rule: +inf for no objects (not a_hi: the caller takes min with the command's accel).
        assert course_cap([], [], [], cap_params(control__course_cap=cap)) == math.inf

    def test_all_caps_by_the_soft_transform_of_the_most_urgent_object(self):
        # Rule (course_cap "all"): c = C_s(k_p·p + k_d·ṗ; Γ_u), the cap min over the objects
        # of a_hi − w·(a_hi − c). SHAPE_PARAMS' Γ_u: t = -6, [-1, 1], α = 0.8, β = 1, so
        # z = -0.8(u + 6), g = 1/(1 + e^z) and C_s = -1 + 2g = tanh(0.4(u + 6)). k_p = 1,
        # k_d = 0.5; p = (-4, -10), ṗ = (-2, 1): u = (-5, -9.5), c = (tanh 0.4, tanh -1.4).
        # At w = 1 the min is tanh(-1.4); ignoring ṗ would give tanh(-1.6); a max, tanh(0.4).
        params = cap_params(control__k_d=0.5)
        p, pd = [-4.0, -10.0], [-2.0, 1.0]
        cap = course_cap(p, pd, [1.0, 1.0], params)
        assert cap == pytest.approx(T_B, abs=1e-12)
        shape = params.control.accel_shape.shape()
        assert cap == pytest.approx(float(soft_constraint(-9.5, shape)[0]), abs=1e-12)
        # One -inf object among them: full brake, as with "hard".
        assert course_cap([-4.0, NEG], [0.0, 0.0], [1.0, 1.0], params) == -1.0

    def test_all_blends_each_objects_cap_by_its_weight(self):
        # Rule: a_hi − w·(a_hi − c) per object, then the min. The weight 0.625 is that of a
        # miss m = 1.5 with margin 1.6 (band [1.2, 2.0]: (2.0 − 1.5)/0.8; see
        # test_the_weight_across_the_soft_band_of_the_margin). Same objects as above:
        # - w = (1, 0.625): (tanh 0.4, 1 − 0.625·(1 − tanh(-1.4))); the second, -0.178, is min.
        # - w = (0.625, 0): (1 − 0.625·(1 − tanh 0.4), 1): the first, 0.612 (a min of the caps
        #   blended by the largest weight would give the -0.178 again).
        # - -inf at w = 0.5 beside tanh 0.4 at w = 1: (tanh 0.4, 1 − 0.5·2 = 0): min 0.
        params = cap_params(control__k_d=0.5)
        p, pd = [-4.0, -10.0], [-2.0, 1.0]
        got = course_cap(p, pd, [1.0, 0.625], params)
        assert got == pytest.approx(1.0 - 0.625 * (1.0 - T_B), abs=1e-12)
        assert got == pytest.approx(-0.178345, abs=1e-6)
        got = course_cap(p, pd, [0.625, 0.0], params)
        assert got == pytest.approx(1.0 - 0.625 * (1.0 - T_A), abs=1e-12)
        assert course_cap([-4.0, NEG], [-2.0, 0.0], [1.0, 0.5], params) == pytest.approx(
            0.0, abs=1e-12
        )
        # And a weight of 0 caps nothing: a_hi, not c.
        assert course_cap(p, pd, [0.0, 0.0], params) == 1.0

    def test_the_blended_cap_of_a_weight_from_the_pipeline(self):
        # The weight as collision_course computes it feeds the cap: the ego turning at
        # -0.12 rad/s past a fixed object (see above) with margin 1.0 has w = TURN_WEIGHT;
        # the object's p = -3 (k_p = 1, k_d = 0): c = tanh(0.4·3)
        # and the cap 1 − w·(1 − tanh 1.2). The ego as wide as the object (radius 0.85 m).
        labels = label_image(8, 4, range(0, 2), range(1, 3))
        potential, rate = np.array([0.0, -3.0]), np.array([0.0, 0.0])
        tau = np.array([np.inf, TAU])
        params = SHAPE_PARAMS.replace("control.course_margin", 1.0)
        params = params.replace("vehicle.radius_m", 0.85)
        state = initial_state(labels=2)
        for k in range(5):
            weight, _, state = course_of(
                labels,
                potential,
                rate,
                params,
                band=slice(2, 3),
                tau=tau,
                state=state,
                heading_rad=-0.12 * k * DT_S,
            )
        on = weight > 0
        assert on.tolist() == [False, True]
        cap = course_accel_cap(potential[on], rate[on], weight[on], params)
        w = TURN_WEIGHT
        assert weight[1] == pytest.approx(w, abs=1e-9)
        assert cap == pytest.approx(1.0 - w * (1.0 - math.tanh(1.2)), abs=1e-9)

    def test_all_uses_every_parameter_of_the_accel_shape(self):
        # The same rule on Γ_u = <t -2, [-0.5, 0.8], α 1, β 2> with k_p = 2: p = -1.5 gives
        # u = -3, z = -(u - t - c_mid) = -(-3 + 2 - 0.15) = 1.15, g = (1 + e^1.15)^(-1/2),
        # c = -0.5·(1 - g) + 0.8·g; at w = 0.5 the cap is 0.8 − 0.5·(0.8 − c).
        params = cap_params(
            control__k_p=2.0,
            control__accel_shape__translation=-2.0,
            control__accel_shape__range_min=-0.5,
            control__accel_shape__range_max=0.8,
            control__accel_shape__alpha=1.0,
            control__accel_shape__beta=2.0,
        )
        g = (1.0 + math.exp(1.15)) ** -0.5
        expected = -0.5 * (1.0 - g) + 0.8 * g
        cap = course_cap([-1.5], [0.0], [1.0], params)
        assert cap == pytest.approx(expected, abs=1e-12)
        shape = params.control.accel_shape.shape()
        assert cap == pytest.approx(float(soft_constraint(-3.0, shape)[0]), abs=1e-12)
        half = course_cap([-1.5], [0.0], [0.5], params)
        assert half == pytest.approx(0.8 - 0.5 * (0.8 - expected), abs=1e-12)


# The ego's share of the closing speed ------------------------------------------------------------

#: 320×240, 90°: fx = 160, the horizon at row 120. With the camera 1 m up, a ground point at
#: depth Z is at row 120 + 160/Z: 8 m at row 140.
SHARE_CAMERA = PinholeCamera(320, 240, 160.0, 160.0, 120.0)


def shares(tau, bottom, speed) -> list[float]:
    got = ego_share(
        np.array(tau, dtype=np.float64),
        np.array(bottom, dtype=np.float64),
        speed,
        camera=SHARE_CAMERA,
        mount_height_m=1.0,
    )
    return got.tolist()


class TestEgoShare:
    def test_the_share_is_the_ego_speed_over_the_closing_speed(self):
        # Rule (ego_share): σ = v·τ/Z, Z = fx·h/(v_bottom − cy), clipped to [0, 1]. An object
        # 8 m ahead (bottom row 140) with the ego at 2 m/s:
        # - static: τ = 4 s, σ = 2·4/8 = 1;
        # - coming at 2 m/s itself: closing 4 m/s, τ = 2 s, σ = 0.5;
        # - coming at 6 m/s: closing 8 m/s, τ = 1 s, σ = 0.25;
        # - a lead pulling away at 1 m/s: closing 1 m/s, τ = 8 s, σ = 2, clipped to 1.
        assert shares([4.0, 2.0, 1.0, 8.0], [140.0] * 4, 2.0) == pytest.approx(
            [1.0, 0.5, 0.25, 1.0], abs=1e-12
        )
        # The same at 16 m (bottom row 130): τ = 8 s static, 4 s coming at 2 m/s.
        assert shares([8.0, 4.0], [130.0, 130.0], 2.0) == pytest.approx([1.0, 0.5], abs=1e-12)

    def test_a_standing_ego_has_no_share(self):
        # Rule: v = 0 gives σ = 0 for anything closing in: it comes by itself.
        assert shares([2.0, 0.5], [140.0, 180.0], 0.0) == [0.0, 0.0]

    @pytest.mark.parametrize(
        ("tau", "bottom"),
        [
            (2.0, 120.0),  # the bottom on the horizon: infinitely far, no depth
            (2.0, 110.0),  # above it: not standing on the ground in view
            (2.0, np.nan),  # absent
            (np.inf, 140.0),  # no τ
            (np.nan, 140.0),
            (-3.0, 140.0),  # receding
            (0.0, 140.0),  # τ = 0 (blocked): nothing to divide
        ],
    )
    def test_the_share_is_unknown_without_a_depth_or_an_approach(self, tau, bottom):
        assert np.isnan(shares([tau], [bottom], 2.0)[0])

    def test_braking_ramps_in_over_the_share(self):
        # Rule (braking_share): clip((σ − 0.25)/(0.75 − 0.25), 0, 1), 1 where σ is unknown.
        lo, hi = BRAKING_SHARE_RAMP
        assert (lo, hi) == (0.25, 0.75)
        got = braking_share(np.array([0.0, 0.25, 0.5, 0.625, 0.75, 1.0, np.nan]))
        assert got.tolist() == pytest.approx([0.0, 0.0, 0.5, 0.75, 1.0, 1.0, 1.0], abs=1e-12)

    @settings(max_examples=200, deadline=None)
    @given(
        tau=st.floats(0.01, 30.0),
        bottom=st.floats(120.5, 240.0),
        speed=st.floats(0.0, 10.0),
        more=st.floats(0.0, 5.0),
    )
    def test_more_own_speed_never_brakes_less_and_the_ramp_is_continuous(
        self, tau, bottom, speed, more
    ):
        # Rules: σ and the braking share rise with the ego's speed (same τ and depth); the
        # share is 2-Lipschitz in σ (a ramp, not a step) and stays in [0, 1].
        a, b = shares([tau], [bottom], speed)[0], shares([tau], [bottom], speed + more)[0]
        assert 0.0 <= a <= b <= 1.0
        wa, wb = braking_share(np.array([a, b])).tolist()
        assert 0.0 <= wa <= wb <= 1.0
        assert wb - wa <= 2.0 * (b - a) + 1e-12


@settings(max_examples=100, deadline=None)
@given(
    data=st.data(),
    count=st.integers(1, 4),
    drop=st.floats(0.0, 20.0),
    heavier=st.floats(0.0, 1.0),
    which=st.integers(0, 3),
)
def test_the_cap_is_monotone_and_all_is_never_looser_than_hard(data, count, drop, heavier, which):
    # Rules: C_s is increasing, so (k_d = 0) lowering any object's potential never raises the
    # "all" cap; a larger weight never raises either cap (a_hi − w·(a_hi − c) with c <= a_hi);
    # the cap is (a_hi − a_min)-Lipschitz in the weights (a blend, not a step at w > 0); "all"
    # adds a cap to "hard" and so never allows more; both stay in Γ_u's range [-1, 1].
    potential = data.draw(hnp.arrays(np.float64, count, elements=_POTENTIALS))
    weight = data.draw(hnp.arrays(np.float64, count, elements=st.floats(0.0, 1.0)))
    rate = np.zeros_like(potential)
    soft = cap_params(control__course_cap="all")
    hard = cap_params(control__course_cap="hard")
    cap = course_accel_cap(potential, rate, weight, soft)
    assert -1.0 <= cap <= course_accel_cap(potential, rate, weight, hard) <= 1.0
    lower = potential.copy()
    lower[which % count] -= drop
    assert course_accel_cap(lower, rate, weight, soft) <= cap
    more = weight.copy()
    more[which % count] = min(more[which % count] + heavier, 1.0)
    for params in (soft, hard):
        before = course_accel_cap(potential, rate, weight, params)
        after = course_accel_cap(potential, rate, more, params)
        assert after <= before
        assert before - after <= 2.0 * float(np.max(more - weight)) + 1e-12


def render_box(depth_m: float, width: int = 320, height: int = 240) -> np.ndarray:
    """Label 1: a frontal box 1 m wide, 1.2 m tall, standing on the ground straight ahead at
    `depth_m` (90° field of view, fx = width/2, the camera 1 m above the ground as by default,
    pixel-centre coverage): its image scale grows as 1/Z."""
    fx = width / 2.0
    labels = np.zeros((height, width), dtype=np.uint16)
    row = np.arange(height) + 0.5 - height / 2.0  # below the horizon > 0
    rows = (row >= -fx * 0.2 / depth_m) & (row <= fx * 1.0 / depth_m)
    cols = np.abs(np.arange(width) + 0.5 - width / 2.0) <= fx * 0.5 / depth_m
    labels[np.ix_(rows, cols)] = 1
    return labels


def approach_box(margin: float, *, speed_mps: float) -> list:
    """`run_pipeline`'s outputs, open loop, for `render_box` from 12 m to 2.25 m in 40 frames
    (closing at 2.5 m/s) with the ego's odometry at `speed_mps`: course_margin `margin`, eq. 9
    off, the guidance asking for full acceleration."""
    params = (
        Params().replace("control.course_margin", margin).replace("control.tau_rate_brake", 0.0)
    )
    state = initial_state()
    outs = []
    for k in range(40):
        labels = render_box(12.0 - 0.25 * k)
        frame = Frame(
            labels=labels,
            depth_m=np.where(labels > 0, 5.0, np.inf).astype(np.float32),
            t_s=k * DT_S,
            dt_s=DT_S,
            desired_accel=1.0,
            speed_mps=speed_mps,
        )
        out = run_pipeline(frame, params, state, full=False)
        state = out.state
        outs.append(out)
    return outs


def box_share(out, speed_mps: float) -> float:
    """`ego_share` of the box (label 1) in a `run_pipeline` output, from its τ and bottom edge."""
    tau, bottom = out.tau_s[1:2], out.scales.bottom_row_px[1:2]
    return float(ego_share(tau, bottom, speed_mps, camera=SHARE_CAMERA, mount_height_m=1.0)[0])


def test_run_pipeline_caps_the_chosen_command_not_every_column():
    # Rule (run_pipeline): the course cap is applied to the chosen command's accel after
    # sd_control, max(a_min, min(accel, cap)), no longer to every column's a_max. The ego
    # drives at 2.5 m/s toward a static box straight ahead (constant bearing: m = 0, w = 1)
    # from 12 m to 2.25 m, open loop; course_margin 2 against 0 (off), eq. 9 off in both.
    # With the course cap on, sd_control's input and choice are those with it off (bit for
    # bit: the control set, the column), and the accel is min(accel with it off,
    # a_hi − 1·(a_hi − C_s(k_p·p + k_d·ṗ))) from the object's own (p, ṗ), full brake once
    # p = -inf. Capping every column's a_max before the choice (the old rule) would change the
    # control set in the columns away from the box; no cap at all would break the accel.
    runs = {margin: approach_box(margin, speed_mps=2.5) for margin in (0.0, 2.0)}
    control = Params().control
    shape = control.accel_shape.shape()
    lowered = 0
    for k, (off, on) in enumerate(zip(runs[0.0], runs[2.0], strict=True)):
        assert not off.on_course.any()
        assert on.control_set.a_max.tobytes() == off.control_set.a_max.tobytes()
        assert (
            on.control_set.eroded_potential.tobytes() == off.control_set.eroded_potential.tobytes()
        )
        assert on.command.column == off.command.column
        cap = math.inf
        if on.on_course[1]:
            p, pd = float(on.hard_potential[1]), float(on.hard_rate[1])
            own = (
                shape.range_min
                if p == NEG
                else float(soft_constraint(control.k_p * p + control.k_d * pd, shape)[0])
            )
            # The box stands still: its braking share is 1 once τ has settled (the first
            # frames' τ is far under the truth, and so is the share computed with it).
            share = float(braking_share(np.array([box_share(on, 2.5)]))[0])
            if k >= 10:
                assert share == 1.0
            cap = shape.range_max - 1.0 * share * (shape.range_max - own)
        expected = max(shape.range_min, min(off.command.accel, cap))
        assert on.command.accel == pytest.approx(expected, abs=1e-12)
        if on.command.accel < off.command.accel - 1e-3:
            lowered += 1
            # Away from the box the columns still allow more than the command gets.
            assert on.control_set.a_max.max() > on.command.accel + 1e-3
    assert lowered >= 10


def test_run_pipeline_does_not_brake_a_standing_ego_for_what_comes_at_it():
    # Rule (braking_shares in capped_by_course): each object's course cap is weighted by its
    # braking share. The box of the test above closes in at 2.5 m/s, now by its own motion
    # towards a standing ego (odometry 0): on a collision course, and its cap weighted by 0,
    # so the command is the one without the course cap, bit for bit. Coming at 1.25 m/s
    # towards the ego at 1.25 m/s, the share is 0.5 once τ has settled (a half cap; the
    # first 1.5 s of τ are up to 25 % high, and so is the share).
    commands = {
        (speed, margin): approach_box(margin, speed_mps=speed)
        for speed, margin in [(0.0, 0.0), (0.0, 2.0), (1.25, 2.0)]
    }
    off, on = commands[0.0, 0.0], commands[0.0, 2.0]
    assert sum(bool(out.on_course[1]) for out in on) >= 30
    assert [o.command.accel for o in on] == [o.command.accel for o in off]
    for out in commands[1.25, 2.0][15:]:
        assert box_share(out, 1.25) == pytest.approx(0.5, abs=0.05)


# 3. Edge memory --------------------------------------------------------------------------------

MEMORY_S = 0.8
EDGE_PARAMS = Params().replace("control.edge_memory_s", MEMORY_S)
#: Driving at cruise speed (above walking pace), a hold runs down with time (`edge_hold_rate`).
CRUISE = EDGE_PARAMS.vehicle.cruise_speed_mps


def previous_state(
    side: list[int], tau: list[float], hold=(0.0, 0.0), reach=(0.0, 0.0)
) -> PipelineState:
    return PipelineState(
        scale_history=np.full((2, len(side)), np.nan),
        tau_s=np.array(tau, dtype=np.float64),
        edge_side=np.array(side, dtype=np.int8),
        edge_hold_s=hold,
        edge_reach=reach,
    )


EMPTY_NOW = measure_label_scales(np.zeros((4, 8), np.uint16), max_label=1)
NEAR_TAU_S = EDGE_MEMORY_FULL_TAU_S - 1.0  # holds the whole half


class TestEdgeReach:
    @pytest.mark.parametrize(
        ("tau", "reach"),
        [
            (0.0, 1.0),  # τ = 0 (blocked, e.g. cut by the image) is as near as it gets
            (EDGE_MEMORY_FULL_TAU_S - 1.0, 1.0),
            (EDGE_MEMORY_FULL_TAU_S, 1.0),
            (2.75, 0.75),  # (3.5 − 2.75) / (3.5 − 2.5)
            (3.0, 0.5),
            (3.25, 0.25),
            (EDGE_MEMORY_TAU_S, 0.0),
            (EDGE_MEMORY_TAU_S + 2.0, 0.0),  # far: it does not count
            (np.inf, 0.0),
            (np.nan, 0.0),  # unknown τ: not near
            (-1.0, 0.0),  # receding (τ < 0): no contact, not near
            (-np.inf, 0.0),
        ],
    )
    def test_hand_values(self, tau, reach):
        # Rule (edge_reach): clip((3.5 − τ) / (3.5 − 2.5), 0, 1) for τ ≥ 0, else 0.
        assert EDGE_MEMORY_FULL_TAU_S == 2.5 and EDGE_MEMORY_TAU_S == 3.5
        assert float(edge_reach(np.array([tau]))[0]) == pytest.approx(reach, abs=1e-12)

    @settings(max_examples=200, deadline=None)
    @given(
        tau=st.floats(0.0, 10.0),
        delta=st.floats(-1e-6, 1e-6),
    )
    def test_a_tiny_change_of_tau_moves_the_reach_by_as_little(self, tau, delta):
        # No knife edge: the reach is Lipschitz in τ with constant 1 / (3.5 − 2.5) s, and never
        # rises as τ grows (a nearer object holds at least as much).
        a, b = edge_reach(np.array([tau, max(0.0, tau + delta)]))
        span = EDGE_MEMORY_TAU_S - EDGE_MEMORY_FULL_TAU_S
        assert abs(a - b) <= abs(delta) / span + 1e-15
        if delta > 0:
            assert b <= a


class TestEdgeMemory:
    @pytest.mark.parametrize(
        ("side", "tau", "hold", "reach"),
        [
            (-1, NEAR_TAU_S, (MEMORY_S, 0.0), (1.0, 0.0)),  # near, left the left edge
            (1, NEAR_TAU_S, (0.0, MEMORY_S), (0.0, 1.0)),  # near, left the right edge
            (-1, 3.0, (MEMORY_S, 0.0), (0.5, 0.0)),  # on the ramp: half of the half
            (1, 3.25, (0.0, MEMORY_S), (0.0, 0.25)),
            (-1, 0.0, (MEMORY_S, 0.0), (1.0, 0.0)),  # τ = 0 (blocked) is near
            (-1, EDGE_MEMORY_TAU_S, (0.0, 0.0), (0.0, 0.0)),  # reach 0: no hold
            (-1, np.nan, (0.0, 0.0), (0.0, 0.0)),  # unknown τ: not near
            (-1, -1.0, (0.0, 0.0), (0.0, 0.0)),  # receding (τ < 0): not near
            (0, NEAR_TAU_S, (0.0, 0.0), (0.0, 0.0)),  # near but not at an edge
        ],
    )
    def test_a_near_object_leaving_at_a_side_holds_that_side(self, side, tau, hold, reach):
        # Rule (edge_memory): a label that touched the left (right) edge in the previous frame
        # and is gone now sets the left (right) hold to edge_memory_s with the reach its τ
        # asks for (edge_reach), if that is above 0; anything else leaves both at 0. Swapping
        # the sides, dropping the reach or the edge test each breaks a row.
        state = previous_state([0, side], [np.nan, tau])
        got, got_reach, now = edge_memory(
            EMPTY_NOW, state, EDGE_PARAMS, dt_s=DT_S, speed_mps=CRUISE
        )
        assert got == hold
        assert got_reach == pytest.approx(reach, abs=1e-12)
        assert now.tolist() == [0, 0]

    def test_the_nearest_of_several_leaving_sets_the_reach(self):
        # Rule: the largest reach of the labels that left a side, here τ 3.25 and 2.75 → 0.75.
        state = previous_state([0, -1, -1, 1], [np.nan, 3.25, 2.75, np.nan])
        hold, reach, _ = edge_memory(EMPTY_NOW, state, EDGE_PARAMS, dt_s=DT_S, speed_mps=CRUISE)
        assert hold == (MEMORY_S, 0.0)
        assert reach == pytest.approx((0.75, 0.0), abs=1e-12)

    def test_an_object_still_in_view_sets_no_hold(self):
        # Rule: only a label *gone* now counts; one that moved in from the left edge is still
        # visible (columns 3..4) and sets nothing. Its current side is 0 (no edge).
        now = measure_label_scales(label_image(8, 4, range(3, 5), range(1, 3)), max_label=1)
        state = previous_state([0, -1], [np.nan, 1.0])
        got, reach, side = edge_memory(now, state, EDGE_PARAMS, dt_s=DT_S, speed_mps=CRUISE)
        assert got == (0.0, 0.0)
        assert reach == (0.0, 0.0)
        assert side.tolist() == [0, 0]

    def test_the_sides_touched_now_are_remembered(self):
        # Rule: the returned side is -1 for a label in column 0, +1 in the last column and 0
        # for labels at neither edge and for label 0 ("nothing", here at every edge).
        labels = np.zeros((4, 8), dtype=np.uint16)
        labels[1:3, 0:2] = 1
        labels[1:3, 6:8] = 2
        labels[1:3, 3:5] = 3
        now = measure_label_scales(labels, max_label=3)
        _, _, side = edge_memory(
            now, initial_state(labels=4), EDGE_PARAMS, dt_s=DT_S, speed_mps=CRUISE
        )
        assert side.tolist() == [0, -1, 1, 0]

    def test_a_label_beyond_the_current_images_labels_is_gone(self):
        # Rule: labels beyond this image's largest label count as gone. Label 2 touched the
        # right edge with τ = 1 s; the image now holds only labels up to 1.
        state = previous_state([0, 0, 1], [np.nan, np.nan, 1.0])
        got, reach, _ = edge_memory(EMPTY_NOW, state, EDGE_PARAMS, dt_s=DT_S, speed_mps=CRUISE)
        assert got == (0.0, MEMORY_S)
        assert reach == (0.0, 1.0)

    def test_the_hold_counts_down_by_dt_and_stops_at_zero(self):
        # Rule: each frame the holds fall by dt, never below 0, and a new departure resets
        # the side to edge_memory_s (not adds to it). The reach stays while the hold lasts.
        state = previous_state([0, 0], [np.nan, np.nan], hold=(0.5, 0.25), reach=(0.5, 1.0))
        got, reach, _ = edge_memory(EMPTY_NOW, state, EDGE_PARAMS, dt_s=DT_S, speed_mps=CRUISE)
        assert got == pytest.approx((0.4, 0.15), abs=1e-12)
        assert reach == (0.5, 1.0)
        got, reach, _ = edge_memory(EMPTY_NOW, state, EDGE_PARAMS, dt_s=0.3, speed_mps=CRUISE)
        assert got[0] == pytest.approx(0.2, abs=1e-12)
        assert got[1] == 0.0
        assert reach == (0.5, 0.0)  # the right hold ended: so did its reach
        again = previous_state([0, -1], [np.nan, 1.0], hold=(0.3, 0.25), reach=(0.5, 1.0))
        got, reach, _ = edge_memory(EMPTY_NOW, again, EDGE_PARAMS, dt_s=DT_S, speed_mps=CRUISE)
        assert got[0] == MEMORY_S
        assert got[1] == pytest.approx(0.15, abs=1e-12)
        assert reach == (1.0, 1.0)

    def test_a_nearer_departure_widens_a_hold_a_farther_one_does_not_narrow_it(self):
        # Rule: a new departure's reach joins a running hold by max.
        for old, tau, new in [(0.25, 3.0, 0.5), (0.75, 3.0, 0.75)]:
            state = previous_state([0, 1], [np.nan, tau], hold=(0.0, 0.5), reach=(0.0, old))
            _, reach, _ = edge_memory(EMPTY_NOW, state, EDGE_PARAMS, dt_s=DT_S, speed_mps=CRUISE)
            assert reach == pytest.approx((0.0, new), abs=1e-12)

    @pytest.mark.parametrize(
        ("speed", "rate"),
        [
            (1.0, 1.0),  # walking pace
            (CRUISE, 1.0),  # faster: still time (a hold is never shorter)
            (0.5, 0.5),
            (0.1, EDGE_HOLD_MIN_RATE),
            (0.0, EDGE_HOLD_MIN_RATE),  # standing: four times slower, not never
        ],
    )
    def test_the_hold_runs_down_slower_while_the_ego_stands_or_creeps(self, speed, rate):
        # Rule (edge_hold_rate): a hold falls by dt·clip(v/1 m/s, EDGE_HOLD_MIN_RATE, 1) per
        # frame, v the odometry speed: an object beside a standing ego stays beside it.
        assert (EDGE_HOLD_MIN_RATE, EDGE_HOLD_FULL_SPEED_MPS) == (0.25, 1.0)
        assert edge_hold_rate(speed) == pytest.approx(rate, abs=1e-12)
        state = previous_state([0, 0], [np.nan, np.nan], hold=(0.5, 0.25), reach=(0.5, 1.0))
        got, reach, _ = edge_memory(EMPTY_NOW, state, EDGE_PARAMS, dt_s=DT_S, speed_mps=speed)
        assert got == pytest.approx((0.5 - DT_S * rate, 0.25 - DT_S * rate), abs=1e-12)
        assert reach == (0.5, 1.0)

    @settings(max_examples=100, deadline=None)
    @given(st.floats(0.0, 30.0), st.floats(0.0, 5.0))
    def test_the_rate_never_falls_with_speed_and_has_no_step(self, speed, more):
        a, b = edge_hold_rate(speed), edge_hold_rate(speed + more)
        assert EDGE_HOLD_MIN_RATE <= a <= b <= 1.0
        assert b - a <= more / EDGE_HOLD_FULL_SPEED_MPS + 1e-12

    @pytest.mark.parametrize("ulps", [-2, -1, 0, 1, 2])
    def test_a_hold_ends_on_the_same_frame_whatever_the_last_bits(self, ulps):
        # Rule: a hold within EDGE_HOLD_END_S of 0 has ended: one of 0.1 s at dt = 0.1 s ends
        # on the next frame, also a few ulps above 0.1 (a count-down of k·dt lands there).
        hold = 0.1
        for _ in range(abs(ulps)):
            hold = math.nextafter(hold, math.inf if ulps > 0 else -math.inf)
        state = previous_state([0, 0], [np.nan, np.nan], hold=(hold, 0.0), reach=(1.0, 0.0))
        got, reach, _ = edge_memory(EMPTY_NOW, state, EDGE_PARAMS, dt_s=DT_S, speed_mps=CRUISE)
        assert EDGE_HOLD_END_S < 1e-6
        assert got == (0.0, 0.0)
        assert reach == (0.0, 0.0)

    def test_zero_memory_sets_no_hold(self):
        # Rule: edge_memory_s = 0 is off: a near object leaving sets nothing.
        off = Params().replace("control.edge_memory_s", 0.0)
        state = previous_state([0, -1], [np.nan, 1.0])
        assert edge_memory(EMPTY_NOW, state, off, dt_s=DT_S, speed_mps=CRUISE)[:2] == (
            (0.0, 0.0),
            (0.0, 0.0),
        )


def profile_cset(width: int) -> object:
    band = -np.arange(1.0, width + 1.0)[None, :]  # -1, -2, ...: every column distinct
    rate = 0.1 * np.arange(1.0, width + 1.0)[None, :]
    return control_set(band, rate, k_p=1.0, k_d=1.0, accel_shape=ASYM)


class TestBlockSides:
    # A 5-column camera: cx = 2.5, so column 2's centre has bearing exactly 0 (neither side);
    # columns 0, 1 have bearing > 0 (left) and 3, 4 bearing < 0 (right).
    CAMERA_5 = PinholeCamera.from_hfov(5, 4, 90.0)

    @pytest.mark.parametrize(
        ("hold", "blocked"),
        [
            ((0.5, 0.0), {0, 1}),
            ((0.0, 0.5), {3, 4}),
            ((0.5, 0.5), {0, 1, 3, 4}),  # the straight-ahead column stays open
            ((0.0, 0.0), set()),
        ],
    )
    def test_exactly_the_held_half_is_a_hard_constraint(self, hold, blocked):
        # Rule (block_sides): a left hold makes the columns with bearing > 0 -inf (rate 0,
        # a_max = a_min); a right hold those with bearing < 0; every other column and the
        # band profile are untouched. `>=` instead of `>` would also block column 2.
        assert self.CAMERA_5.bearings()[2] == 0.0
        cset = profile_cset(5)
        out = block_sides(cset, hold, self.CAMERA_5)
        for c in range(5):
            if c in blocked:
                assert out.eroded_potential[c] == NEG
                assert out.eroded_rate[c] == 0.0
                assert out.a_max[c] == cset.a_min == -0.7
            else:
                assert out.eroded_potential[c] == cset.eroded_potential[c]
                assert out.eroded_rate[c] == cset.eroded_rate[c]
                assert out.a_max[c] == cset.a_max[c]
        assert out.band_potential.tolist() == cset.band_potential.tolist()
        assert out.band_rate.tolist() == cset.band_rate.tolist()

    @pytest.mark.parametrize(
        ("reach", "left_blocked"),
        [
            # CAMERA_8: fx = 4, column centres at bearings atan(3.5/4) = 41.2°, atan(2.5/4) =
            # 32.0°, atan(1.5/4) = 20.6°, atan(0.5/4) = 7.1°; the left edge at 45°.
            (1.0, [0, 1, 2, 3]),  # bearing > 0
            (0.5, [0, 1]),  # bearing > 22.5°
            (0.25, [0]),  # bearing > 33.75°
            (0.1, [0]),  # bearing > 40.5°
            (0.05, []),  # bearing > 42.75°: no column centre
        ],
    )
    def test_a_partial_reach_holds_the_columns_from_the_edge(self, reach, left_blocked):
        # Rule (block_sides): a left hold with reach r blocks bearing > (1 − r)·45°; a right
        # hold the mirror image, columns 7, 6, ... .
        left = block_sides(profile_cset(8), (1.0, 0.0), CAMERA_8, (reach, 0.0))
        assert np.flatnonzero(np.isneginf(left.eroded_potential)).tolist() == left_blocked
        right = block_sides(profile_cset(8), (0.0, 1.0), CAMERA_8, (0.0, reach))
        mirrored = sorted(7 - c for c in left_blocked)
        assert np.flatnonzero(np.isneginf(right.eroded_potential)).tolist() == mirrored

    def test_a_reach_without_a_hold_blocks_nothing(self):
        out = block_sides(profile_cset(8), (0.0, 0.0), CAMERA_8, (1.0, 1.0))
        assert not np.isneginf(out.eroded_potential).any()

    def test_on_an_even_image_the_hold_is_the_half_from_edge_to_centre(self):
        # W = 8, cx = 4: columns 0..3 are left (bearing > 0), 4..7 right.
        out = block_sides(profile_cset(8), (1.0, 0.0), CAMERA_8)
        assert np.isneginf(out.eroded_potential).tolist() == [c < 4 for c in range(8)]
        out = block_sides(profile_cset(8), (0.0, 1.0), CAMERA_8)
        assert np.isneginf(out.eroded_potential).tolist() == [c >= 4 for c in range(8)]

    def test_the_steering_stays_off_the_held_side(self):
        # Algorithm 2 on a held profile: a goal at column 1 (left) with the left half held
        # is reached through the nearest open column, 4 (bearing < 0), never a held one.
        cset = control_set(np.zeros((1, 8)), np.zeros((1, 8)), k_p=1.0, k_d=0.0, accel_shape=ACCEL)
        theta_d = float(CAMERA_8.column_bearing(1))
        soft = ShapeParams(translation=0.0, range_min=-50.0, range_max=50.0, alpha=0.2, beta=1.0)
        kwargs = {
            "camera": CAMERA_8,
            "desired_bearing_rad": theta_d,
            "desired_accel": 0.5,
            "soft_shape": soft,
            "guidance_gain": 1.0,
            "control_set_gain": 0.0,
            "inertia": 0.0,
        }
        assert sd_control(cset, **kwargs).command.column == 1
        held = sd_control(block_sides(cset, (0.3, 0.0), CAMERA_8), **kwargs).command
        assert held.column == 4
        assert held.steer_rad == pytest.approx(float(CAMERA_8.column_bearing(4)))


@settings(max_examples=60, deadline=None)
@given(
    band=hnp.arrays(
        np.float64, st.tuples(st.integers(1, 3), st.integers(1, 12)), elements=_POTENTIALS
    ),
    hold=st.tuples(st.sampled_from([0.0, 0.5]), st.sampled_from([0.0, 0.5])),
    reach=st.tuples(st.floats(0.0, 1.0), st.floats(0.0, 1.0)),
)
def test_blocking_a_side_never_allows_more_and_touches_only_that_side(band, hold, reach):
    # Rule: block_sides only lowers: a_max and the eroded profile never rise, columns
    # outside the held part of a held half keep their values bit for bit, and the held part
    # is the columns from the edge up to (1 − r) of the edge's bearing (45°).
    camera = PinholeCamera.from_hfov(band.shape[1], 4, 90.0)
    cset = control_set(band, np.zeros_like(band), k_p=1.0, k_d=0.0, accel_shape=ACCEL)
    out = block_sides(cset, hold, camera, reach)
    bearings = camera.bearings()
    held = ((bearings > (1 - reach[0]) * math.pi / 4) & (hold[0] > 0)) | (
        (bearings < -(1 - reach[1]) * math.pi / 4) & (hold[1] > 0)
    )
    assert np.all(out.a_max <= cset.a_max)
    assert np.all(out.a_max[held] == cset.a_min)
    assert np.all(np.isneginf(out.eroded_potential[held]))
    assert out.a_max[~held].tobytes() == cset.a_max[~held].tobytes()
    assert out.eroded_potential[~held].tobytes() == cset.eroded_potential[~held].tobytes()


def test_run_pipeline_holds_the_side_a_near_object_left_by():
    # The wiring in run_pipeline: frame 1 has label 1 at the left edge, cut by the top edge
    # (estimate_tau's rule: τ = 0, blocked, so it is near); in frame 2 it is gone. The left
    # hold becomes edge_memory_s (1 s here), the left half of the 8-column image (columns
    # 0..3) allows only full brake, and a goal at column 1 is steered to through column 4. In
    # frame 3 the hold has counted down by dt driving at cruise speed, by dt/4 standing (the
    # frames' odometry speed, `edge_hold_rate`). Without the object, the goal column is chosen.
    params = Params().replace("control.edge_memory_s", 1.0)
    cruise = params.vehicle.cruise_speed_mps
    theta_d = float(CAMERA_8.column_bearing(1))
    empty = np.zeros((8, 8), dtype=np.uint16)
    for at_edge, held, speed, rate in [
        (True, True, cruise, 1.0),
        (True, True, 0.0, 0.25),
        (False, False, cruise, 1.0),
    ]:
        first = label_image(8, 8, range(0, 2) if at_edge else range(3, 5), range(0, 4))
        state = initial_state()
        outs = []
        for labels in (first, empty, empty):
            frame = frame_of(labels, desired_bearing_rad=theta_d, speed_mps=speed)
            out = run_pipeline(frame, params, state)
            state = out.state
            outs.append(out)
        if held:
            assert outs[1].state.edge_hold_s == (1.0, 0.0)
            assert outs[1].state.edge_reach == (1.0, 0.0)  # τ = 0: the whole half
            assert outs[2].state.edge_hold_s == pytest.approx((1.0 - rate * DT_S, 0.0), abs=1e-12)
            for out in outs[1:]:
                assert out.control_set.a_max[:4].tolist() == [-1.0] * 4
                assert out.command.column == 4
        else:
            assert outs[1].state.edge_hold_s == (0.0, 0.0)
            assert outs[1].state.edge_reach == (0.0, 0.0)
            assert outs[1].command.column == 1


# 4. The coasted τ of a cut label, for the course test ------------------------------------------


def coasting_state(coasted: float, age: float) -> PipelineState:
    """A state for labels 0..2 whose label 1 was last measured `age` s ago, τ now `coasted`."""
    state = initial_state(labels=3)
    return replace(
        state,
        coasted_tau_s=np.array([np.nan, coasted, np.nan]),
        coast_age_s=np.array([np.inf, age, np.inf]),
    )


def cut_scales(cut: bool):
    """Scales of label 1 in an 8×8 image, touching the bottom row when `cut`; label 2 absent."""
    rows = range(4, 8) if cut else range(3, 7)
    return measure_label_scales(label_image(8, 8, range(2, 4), rows), max_label=2)


class TestCoastedCourseTau:
    @pytest.mark.parametrize(
        ("coasted", "age", "expected"),
        [
            (1.2, 0.3, 1.2),  # measured 1.5 s 0.3 s ago: predicted 1.2 s now
            (1.2, 1.0, 1.2),  # age = memory_s (1 s): still used
            (1.2, 1.05, 0.0),  # older than memory_s: no prediction, the blocked τ = 0 stays
            (0.05, 0.3, DT_S),  # predicted below one frame interval: floored at dt
            (-0.1, 0.3, DT_S),  # measured 0.2 s, contact predicted 0.1 s ago: floored at dt
            (-0.4, 0.3, 0.0),  # measured −0.1 s (receding): stays receding, no prediction
            (np.inf, 0.3, 0.0),  # measured not approaching: nothing to predict
        ],
    )
    def test_a_cut_label_takes_its_latest_measurement_advanced(self, coasted, age, expected):
        # Rule (tau_for_course): a label cut by the top or bottom edge gets max(coasted, dt) when
        # its measurement is at most memory_s old and was approaching (coasted + age > 0);
        # otherwise its τ (0: blocked) is kept. A rule without the approaching test would floor
        # the receding rows at dt (on course); one without the age test would use row 3.
        params = Params()
        tau = np.array([np.inf, 0.0, np.inf])
        got = tau_for_course(tau, cut_scales(True), coasting_state(coasted, age), params, dt_s=DT_S)
        assert got[[0, 2]].tolist() == [np.inf, np.inf]
        assert got[1] == pytest.approx(expected, abs=1e-12)

    def test_an_uncut_label_keeps_its_tau(self):
        # Rule: only cut labels are predicted; a measured one keeps its own τ (here 3 s, while
        # the coasted value is 1.2 s).
        tau = np.array([np.inf, 3.0, np.inf])
        state = coasting_state(1.2, 0.3)
        got = tau_for_course(tau, cut_scales(False), state, Params(), dt_s=DT_S)
        assert got.tolist() == tau.tolist()

    def test_estimate_tau_coasts_the_latest_measurement_at_minus_one(self):
        # Rule (estimate_tau): a measured label's coasted τ is its τ with age 0; every later
        # frame without a measurement lowers it by dt and raises the age by dt. Label 1 grows
        # 4 → 5 rows with the ego still (two-frame τ = Δt·s_{k−1}/(s_k − s_{k−1}) = 0.1·4/1 =
        # 0.4 s), then is cut by the bottom row for two frames.
        params = Params().replace("perception.estimator", "two_frame")
        params = params.replace("perception.min_scale_px", 1.0)
        state = initial_state(window_frames=2, labels=3)
        images = [range(2, 6), range(2, 7), range(3, 8), range(3, 8)]
        coasted, ages = [], []
        for rows in images:
            scales = measure_label_scales(label_image(8, 8, range(2, 4), rows), max_label=2)
            _, _, state = estimate_tau(scales, state, params, dt_s=DT_S)
            coasted.append(float(state.coasted_tau_s[1]))
            ages.append(float(state.coast_age_s[1]))
        assert np.isnan(coasted[0]) and ages[0] == math.inf  # first seen: no τ yet
        assert coasted[1] == pytest.approx(0.4, abs=1e-12) and ages[1] == 0.0
        assert coasted[2:] == pytest.approx([0.3, 0.2], abs=1e-12)
        assert ages[2:] == pytest.approx([0.1, 0.2], abs=1e-12)


# 5. The contact threshold scales with the object's size -----------------------------------------


class TestSizeRatio:
    def test_the_ratio_is_ego_radius_over_typical_height_times_height_over_half_width(self):
        # Rule (size_ratio): ρ = (r_ego/1.7)·(h/fx)/a. h = 34 px, fx = 320, a = 0.05:
        # (0.5/1.7)·(34/320)/0.05 = 0.625 (34/320 = 0.10625, /0.05 = 2.125, ·0.5/1.7 = 0.625).
        got = size_ratio(
            np.array([np.nan, 34.0, 34.0]),
            np.array([np.nan, 0.05, 0.0]),
            fx_px=320.0,
            ego_radius_m=0.5,
        )
        assert np.isnan(got[0]) and np.isnan(got[2])  # absent; zero width
        assert got[1] == pytest.approx(0.625, abs=1e-12)

    @pytest.mark.parametrize(
        ("size", "weight"),
        [
            (1.0, (1.25 + INWARD) / 0.5),  # as wide as the ego: M = margin 1, band [0.75, 1.25]
            (np.nan, (1.25 + INWARD) / 0.5),  # unknown size: as wide as the ego
            (3.0, 1.0),  # narrow (a person): M = 1·(1 + 3)/2 = 2, band [1.5, 2.5]
            (0.4, 0.0),  # wide (a car): M = 0.7, band [0.525, 0.875]: |c| = 0.997 beyond
            (0.7, (1.0625 + INWARD) / 0.425),  # M = 0.85, band [0.6375, 1.0625]: 0.155
        ],
    )
    def test_the_threshold_is_the_margin_times_one_plus_the_ratio_over_two(self, size, weight):
        # Rule (course_weight): M = margin·(1 + ρ)/2 and w = clip((1.25·M − |c|)/(0.5·M), 0,
        # 1), here for the inward drift (c = INWARD) of the tests above. Without the ratio
        # every row would be 0.507; with (1 + ρ) instead of (1 + ρ)/2 the first row would be 1.
        u, a = band_centroids(left_object_band(), labels=2, camera=CAMERA_8)
        tau = np.array([np.inf, TAU])
        inward = bearing_rate(history_of(-0.12), DT_S)  # m = -1.5, c = INWARD
        got = course_weight(tau, u, a, inward, margin=1.0, size=np.array([np.nan, size]))
        assert got[0] == 0.0
        assert got[1] == pytest.approx(weight, abs=1e-9)


# 6. Objects cut by, or gone through, a side edge keep their course weight ----------------------


def side_state(
    *, weight: float, age: float, at_side: int, exited: bool, coasted: float, coast_age: float
) -> PipelineState:
    """A state for labels 0..2: label 1 was last seen whole `age` s ago with course weight
    `weight`, touched side `at_side` (-1, 0, +1) in the previous frame, and its τ coasts at
    `coasted`, last measured `coast_age` s ago."""
    return replace(
        initial_state(labels=3),
        edge_side=np.array([0, at_side, 0], dtype=np.int8),
        course_weight=np.array([0.0, weight, 0.0]),
        course_age_s=np.array([np.inf, age, np.inf]),
        exited_side=np.array([False, exited, False]),
        coasted_tau_s=np.array([np.nan, coasted, np.nan]),
        coast_age_s=np.array([np.inf, coast_age, np.inf]),
    )


def side_scales(cols: range | None):
    """Scales of label 1 over `cols` of an 8×8 image (rows 3..6, no top or bottom cut), or of
    an image without it (None)."""
    labels = np.zeros((8, 8), dtype=np.uint16)
    if cols is not None:
        labels = label_image(8, 8, cols, range(3, 7))
    return measure_label_scales(labels, max_label=2)


#: The side memory is off by default; these tests turn it on for 1 s.
MEMORY_ON = Params().replace("control.course_memory_s", 1.0)


class TestSideMemory:
    def test_a_label_cut_by_a_side_keeps_the_larger_weight(self):
        # Rule: at the side edge the weight is max(now, last whole); the remembered weight is
        # not overwritten by the cut one, and its age grows by dt.
        state = side_state(weight=0.6, age=0.0, at_side=0, exited=False, coasted=2.0, coast_age=0)
        tau = np.array([np.inf, 2.0, np.inf])
        for now, used in [(0.1, 0.6), (0.8, 0.8)]:
            course = np.array([0.0, now, 0.0])
            weight, got_tau, nxt = side_memory(
                course, tau, side_scales(range(0, 2)), state, state, MEMORY_ON, dt_s=DT_S
            )
            assert weight.tolist() == [0.0, used, 0.0]
            assert got_tau.tolist() == tau.tolist()  # in view: its own τ
            assert nxt.course_weight[1] == 0.6 and nxt.course_age_s[1] == DT_S
            assert not nxt.exited_side[1]

    def test_a_label_seen_whole_takes_its_own_weight_and_resets_the_memory(self):
        state = side_state(weight=0.6, age=0.5, at_side=-1, exited=False, coasted=2.0, coast_age=0)
        course = np.array([0.0, 0.1, 0.0])
        tau = np.array([np.inf, 2.0, np.inf])
        weight, _, nxt = side_memory(
            course, tau, side_scales(range(2, 4)), state, state, MEMORY_ON, dt_s=DT_S
        )
        assert weight[1] == 0.1
        assert nxt.course_weight[1] == 0.1 and nxt.course_age_s[1] == 0.0

    @pytest.mark.parametrize(
        ("at_side", "exited", "age", "coasted", "coast_age", "weight", "tau"),
        [
            (1, False, 0.2, 1.3, 0.1, 0.6, 1.3),  # just left on the right: remembered
            (0, True, 0.5, 0.9, 0.6, 0.6, 0.9),  # left earlier, still out of sight
            (-1, False, 0.2, 0.02, 0.1, 0.6, DT_S),  # coasted below dt: floored at dt
            (1, False, 0.95, 1.3, 0.1, 0.0, np.inf),  # weight 1.05 s old > course_memory_s
            (0, False, 0.2, 1.3, 0.1, 0.0, np.inf),  # vanished mid-image: not through a side
            (1, False, 0.2, -0.4, 0.3, 0.0, np.inf),  # receding when measured: not a hazard
        ],
    )
    def test_a_label_gone_through_a_side_keeps_its_weight_and_coasts_its_tau(
        self, at_side, exited, age, coasted, coast_age, weight, tau
    ):
        # Rule: gone after touching a side (or gone through one before), its weight is the
        # remembered one while that is at most course_memory_s (1 s here) old, and its τ is the
        # coasted τ floored at dt, if it was approaching when measured; otherwise 0 and +inf.
        state = side_state(
            weight=0.6,
            age=age,
            at_side=at_side,
            exited=exited,
            coasted=coasted,
            coast_age=coast_age,
        )
        course = np.zeros(3)
        course_tau = np.full(3, np.inf)
        got_weight, got_tau, nxt = side_memory(
            course, course_tau, side_scales(None), state, state, MEMORY_ON, dt_s=DT_S
        )
        assert got_weight[1] == pytest.approx(weight, abs=1e-12)
        assert got_tau[1] == pytest.approx(tau, abs=1e-12)
        assert nxt.exited_side[1] == (at_side != 0 or exited)
        assert nxt.course_age_s[1] == pytest.approx(age + DT_S, abs=1e-12)

    def test_course_memory_zero_the_default_turns_it_off(self):
        params = Params()
        assert params.control.course_memory_s == 0.0
        state = side_state(weight=0.6, age=0.0, at_side=1, exited=False, coasted=1.3, coast_age=0)
        course = np.array([0.0, 0.0, 0.0])
        weight, _, _ = side_memory(
            course, np.full(3, np.inf), side_scales(None), state, state, params, dt_s=DT_S
        )
        assert weight.tolist() == [0.0, 0.0, 0.0]

    def test_run_pipeline_brakes_for_an_object_on_course_that_left_through_a_side(self):
        # The wiring: label 1 was on a collision course (weight 1) at the right edge in the
        # previous frame, its τ measured 1.0 s then; now the image is empty. Coasted, its τ is
        # 0.9 s, inside the hard range [0, 1.5]: C_h = -inf, so the cap is a_min and the
        # command brakes fully though guidance asks for full throttle. With course_memory_s =
        # 0 (the default) it is forgotten and the command is free to accelerate.
        state = side_state(weight=1.0, age=0.0, at_side=1, exited=False, coasted=1.0, coast_age=0)
        empty = np.zeros((8, 8), dtype=np.uint16)
        frame = frame_of(empty, desired_accel=1.0)
        out = run_pipeline(frame, MEMORY_ON, state)
        assert out.command.accel == Params().control.accel_shape.range_min
        assert bool(out.on_course[1])
        free = run_pipeline(frame, Params(), state)
        assert free.command.accel > 0.0
        assert not free.on_course.any()

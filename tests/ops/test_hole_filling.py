import numpy as np
import pytest

from mscv_viz.ops.hole_filling import fill_inconsistent, kitti_interpolate

N = np.nan


def devkit_reference(disp: np.ndarray) -> np.ndarray:
    """A line-by-line transcription of the devkit's loops (invalid = -1), for comparison."""
    d = np.where(np.isfinite(disp) & (disp >= 0), disp, -1.0).astype(np.float64)
    H, W = d.shape
    for v in range(H):
        count = 0
        for u in range(W):
            if d[v, u] >= 0:
                if count >= 1:
                    u1, u2 = u - count, u - 1
                    if u1 > 0 and u2 < W - 1:
                        d[v, u1 : u2 + 1] = min(d[v, u1 - 1], d[v, u2 + 1])
                count = 0
            else:
                count += 1
        for u in range(W):
            if d[v, u] >= 0:
                d[v, :u] = d[v, u]
                break
        for u in range(W - 1, -1, -1):
            if d[v, u] >= 0:
                d[v, u + 1 :] = d[v, u]
                break
    for u in range(W):
        for v in range(H):
            if d[v, u] >= 0:
                d[:v, u] = d[v, u]
                break
        for v in range(H - 1, -1, -1):
            if d[v, u] >= 0:
                d[v + 1 :, u] = d[v, u]
                break
    return np.where(d >= 0, d, np.nan)


@pytest.mark.parametrize(
    ("row", "expected"),
    [
        ([N, 5, N, N, 2, N], [5, 5, 2, 2, 2, 2]),  # ends extrapolated, interior run takes the min
        ([3, N, N, 7], [3, 3, 3, 7]),
        ([8, -1, 4, N, 6], [8, 4, 4, 4, 6]),  # negative values are holes too
        ([0, N, 2], [0, 0, 2]),  # a true 0 is a valid prediction
        ([N, N, N], [N, N, N]),
    ],
)
def test_hand_worked_rows(row, expected):
    np.testing.assert_array_equal(kitti_interpolate(np.array([row], np.float32)), [expected])


def test_columns_fill_empty_top_and_bottom_rows_only():
    disp = np.array([[N, N, N], [1, N, 3], [N, N, N], [4, 5, 6], [N, N, N]], np.float32)
    expected = [[1, 1, 3], [1, 1, 3], [N, N, N], [4, 5, 6], [4, 5, 6]]
    np.testing.assert_array_equal(kitti_interpolate(disp), expected)
    assert np.isnan(kitti_interpolate(disp)[2]).all()  # the devkit leaves interior empty rows


def test_matches_devkit_loops_on_random_sparse_maps():
    rng = np.random.default_rng(1)
    for _ in range(20):
        disp = rng.uniform(0, 50, (9, 13)).astype(np.float32)
        disp[rng.random(disp.shape) < rng.uniform(0.3, 0.95)] = np.nan
        disp[rng.integers(0, 9)] = -1  # a whole empty row somewhere
        np.testing.assert_array_equal(kitti_interpolate(disp), devkit_reference(disp))


@pytest.mark.parametrize("native", ["1", "0"])
def test_fill_inconsistent_takes_the_background_neighbour(native, monkeypatch):
    monkeypatch.setenv("MSCV_VIZ_NATIVE", native)  # the kernel where it is built, and the NumPy rule
    disparity = np.array([[7.0, 7.0, 30.0, 10.0, 12.0, 12.0]], np.float32)
    consistent = np.array([[False, False, True, False, True, True]])
    filled = fill_inconsistent(disparity, consistent)
    # Left border run: the nearest consistent value; inner run: the smaller neighbour (background).
    np.testing.assert_array_equal(filled, [[30.0, 30.0, 30.0, 12.0, 12.0, 12.0]])
    nothing = np.zeros_like(consistent)
    np.testing.assert_array_equal(fill_inconsistent(disparity, nothing), disparity)  # no row to fill from

import numpy as np
import pytest

from mscv_viz.train import proxy


def test_census_teacher_keeps_only_pixels_both_matchers_agree_on(monkeypatch):
    census = np.array([[10.0, 10.0, np.nan, 20.0]], np.float32)
    second = np.array([[10.9, 11.2, 5.0, np.nan]], np.float32)
    monkeypatch.setattr("mscv_viz.baselines.census_sgm.census_sgm_disparity", lambda left, right, num_disp: census)
    monkeypatch.setattr("mscv_viz.baselines.sgbm.sgbm_padded", lambda left, right, mode: second)
    image = np.zeros((1, 4, 3), np.uint8)
    label = proxy.proxy_labels(image, image, "census-sgm")
    np.testing.assert_array_equal(label, [[10.0, np.nan, np.nan, np.nan]])  # within 1 px; NaN on either side drops
    assert proxy.labelled_share(label) == 0.25


def test_unknown_teacher_is_a_clear_error():
    with pytest.raises(
        ValueError, match="unknown proxy teacher 'x'; choose one of census-sgm, sgbm, net:WEIGHTS, self:WEIGHTS"
    ):
        proxy.proxy_labels(None, None, "x")


@pytest.mark.filterwarnings("ignore:UNTRAINED MSCVNet")
def test_a_network_teacher_labels_where_its_left_right_check_holds(tmp_path):
    from mscv_viz.inference import load_model, predict

    rng = np.random.default_rng(2)
    left = (rng.random((64, 160, 3)) * 255).astype(np.uint8)
    right = np.roll(left, -5, axis=1)
    label = proxy.proxy_labels(left, right, "net:untrained")
    expected = predict(left, right, model=load_model("untrained"), fill=False)
    np.testing.assert_array_equal(label, expected)
    assert 0 < proxy.labelled_share(label) < 1  # the check drops some pixels (the rolled-in columns)
    assert proxy.teacher_key("net:untrained") == "net-untrained"
    weights = tmp_path / "w.pt"
    weights.write_bytes(b"one")
    key = proxy.teacher_key(f"net:{weights}")
    weights.write_bytes(b"two")
    assert key.startswith("net-") and proxy.teacher_key(f"net:{weights}") != key  # new weights, new labels


def test_labels_of_a_known_shift_are_right_where_kept():
    rng = np.random.default_rng(1)
    left = (rng.random((48, 400, 3)) * 255).astype(np.uint8)
    right = np.roll(left, -7, axis=1)
    label = proxy.proxy_labels(left, right)
    kept = label[np.isfinite(label)]
    assert proxy.labelled_share(label) > 0.5 and np.abs(kept - 7).max() <= 1.0


def _textured_pair(shift: int, shape=(48, 200)):
    rng = np.random.default_rng(3)
    left = (rng.random((*shape, 3)) * 255).astype(np.uint8)
    return left, np.roll(left, -shift, axis=1)


def test_arbitration_keeps_whichever_label_the_pair_confirms():
    left, right = _textured_pair(6)
    H, W = left.shape[:2]
    student = np.full((H, W), 6.0, np.float32)
    teacher = np.full((H, W), 6.4, np.float32)  # within AGREEMENT_PX: the student's stays
    student[:, 100:] = 13.0  # the student wrong on the right half ...
    teacher[:, :100] = 2.0  # ... the teacher on the left half
    student[:10] = np.nan  # a row band only the teacher labels
    teacher[-10:, 60:] = np.nan  # and one only the student does
    label = proxy.arbitrate(left, right, student, teacher)
    inner = slice(20, 38)
    np.testing.assert_array_equal(label[inner, 20:90], 6.0)  # the student's, the teacher's was wrong
    np.testing.assert_array_equal(label[inner, 120:190], np.float32(6.4))  # the teacher's, the student's was wrong
    np.testing.assert_array_equal(label[:10], teacher[:10])
    np.testing.assert_array_equal(label[-10:, 60:], student[-10:, 60:])
    both_nan = np.full((H, W), np.nan, np.float32)
    assert np.isnan(proxy.arbitrate(left, right, both_nan, both_nan)).all()


def test_self_teacher_arbitrates_the_networks_labels_against_the_census_teachers(monkeypatch):
    left, right = _textured_pair(5, (32, 96))
    census = np.full(left.shape[:2], 5.0, np.float32)
    monkeypatch.setattr(proxy, "census_labels", lambda left, right: census)
    label = proxy.proxy_labels(left, right, "self:untrained")
    assert np.isfinite(label).all()  # the census label fills every pixel the network leaves
    assert proxy.teacher_key("self:untrained") == "self-untrained"
    assert proxy.network_weights("self:") is None and proxy.network_weights("net:x") == "x"
    with pytest.raises(ValueError, match="unknown proxy teacher 'self:'"):
        proxy.proxy_labels(left, right, "self:")

"""Real pairs without ground truth: domains weighted so that none drowns the others."""

import collections

import numpy as np
import pytest

from mscv_viz.train.data import UnlabeledCrops
from mscv_viz.train.recipe import TrainConfig


class _Pairs:
    """A stand-in manifest: `names` like a PairsManifest's, pairs never read."""

    name = "pairs"

    def __init__(self, names):
        self.names = names

    def __len__(self):
        return len(self.names)


def _crops(counts: dict[str, int], sampling="domain"):
    names = [f"{domain}/{i}/left" for domain, n in counts.items() for i in range(n)]
    return UnlabeledCrops([_Pairs(names)], (32, 64), seed=3, sampling=sampling)


def test_domains_weigh_by_the_square_root_of_their_pairs():
    crops = _crops({"big": 64, "small": 4, "one": 1})
    assert crops.domain_weights == pytest.approx({"big": 8 / 11, "one": 1 / 11, "small": 2 / 11})
    drawn = collections.Counter(crops.domains[crops.pair_of_item(i)] for i in range(6000))
    for domain, weight in crops.domain_weights.items():
        assert drawn[domain] / 6000 == pytest.approx(weight, abs=0.02)
    pairs = [crops.pair_of_item(i) for i in range(6000)]
    assert len({p for p in pairs if crops.domains[p] == "small"}) == 4  # every pair of a domain is drawn


def test_items_are_a_pure_function_of_the_index_and_pairs_mode_is_the_old_order():
    a, b = _crops({"x": 5, "y": 3}), _crops({"x": 5, "y": 3})
    assert [a.pair_of_item(i) for i in range(50)] == [b.pair_of_item(i) for i in range(50)]
    old = _crops({"x": 5, "y": 3}, sampling="pairs")
    assert [old.pair_of_item(i) for i in range(10)] == [i % 8 for i in range(10)]
    with pytest.raises(ValueError, match="sampling must be"):
        _crops({"x": 1}, sampling="uniform")


def test_configs_saved_before_the_census_teacher_resume_with_their_own_labels():
    old = TrainConfig.from_dict({"name": "real-mix-cpu"})
    assert (old.proxy_teacher, old.real_sampling) == ("sgbm", "pairs")
    new = TrainConfig.from_dict(TrainConfig().to_dict())
    assert (new.proxy_teacher, new.real_sampling) == ("census-sgm", "domain")


def test_cache_names_keep_the_sgbm_runs_files():
    crops = _crops({"x": 1})
    crops.cache_dir = __import__("pathlib").Path("/c")
    sample = type("S", (), {"left": np.zeros((2, 2, 3), np.uint8), "right": np.ones((2, 2, 3), np.uint8)})()
    assert crops._cache_path(sample).name.startswith("proxy-census-sgm-")
    crops.teacher = "sgbm"
    assert crops._cache_path(sample).name.startswith("proxy-") and "census" not in crops._cache_path(sample).name


def test_a_network_teacher_is_named_in_its_cache_and_unknown_teachers_are_refused():
    crops = UnlabeledCrops([_Pairs(["x/0/left"])], (32, 64), teacher="net:untrained")
    crops.cache_dir = __import__("pathlib").Path("/c")
    sample = type("S", (), {"left": np.zeros((2, 2, 3), np.uint8), "right": np.ones((2, 2, 3), np.uint8)})()
    assert crops._cache_path(sample).name.startswith("proxy-net-untrained-")
    for bad in ("sgm", "net:"):
        with pytest.raises(ValueError, match="unknown proxy teacher"):
            UnlabeledCrops([_Pairs(["x/0/left"])], (32, 64), teacher=bad)

"""The method registry is the one list of methods: every name resolves, SGBM's match its modes."""

import pytest

from mscv_viz.baselines.sgbm import SGBM_MODES
from mscv_viz.methods import METHOD_NAMES, METHODS, NETWORK_METHODS, SGBM_METHODS, VIEWER_METHODS, get_method


def test_the_registry_names_each_method_once_in_one_kind():
    assert METHOD_NAMES == tuple(METHODS) and len(set(METHOD_NAMES)) == len(METHOD_NAMES)
    assert set(NETWORK_METHODS) | set(SGBM_METHODS) | {"census-sgm"} == set(METHOD_NAMES)
    assert SGBM_METHODS == tuple(SGBM_MODES)  # a new SGBM mode joins the registry
    assert VIEWER_METHODS == ("mscvnet", "sgbm", "sgbm3way", "sgbm-filtered", "census-sgm")  # ONNX gives no stages


@pytest.mark.parametrize("name", SGBM_METHODS)
def test_every_sgbm_entry_resolves(name):
    assert callable(get_method(name))


def test_an_unknown_method_names_the_registry():
    with pytest.raises(ValueError, match="choose one of mscvnet, mscvnet-onnx, sgbm"):
        get_method("nope")

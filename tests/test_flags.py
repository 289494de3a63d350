"""The shared flag groups: names, defaults and choices as both command lines expect them."""

import argparse

import pytest

from mscv_viz import flags
from mscv_viz.datasets import DATASET_NAMES


def parse(add, *argv):
    p = argparse.ArgumentParser()
    add(p)
    return p, p.parse_args(list(argv))


def test_model_group_defaults_and_omissions():
    _, args = parse(flags.add_model_flags)
    assert (args.weights, args.device, args.precision) == (None, "cpu", "auto")
    _, args = parse(lambda p: flags.add_model_flags(p, device=False, precision=None))
    assert vars(args) == {"weights": None}
    _, args = parse(lambda p: flags.add_model_flags(p, precision="fp32"), "--weights", "untrained")
    assert (args.weights, args.precision) == ("untrained", "fp32")


def test_pair_ground_truth_and_dataset_groups():
    _, args = parse(flags.add_pair_flags, "--left", "L.png", "--right", "R.png")
    assert (str(args.left), str(args.right)) == ("L.png", "R.png")
    _, args = parse(flags.add_ground_truth_flags)
    assert (args.gt, args.gt_scale) == (None, None)
    p, _ = parse(flags.add_dataset_flags)
    assert next(a for a in p._actions if a.dest == "dataset").choices == DATASET_NAMES


def test_size_reads_hxw_and_says_what_it_expected():
    assert flags.size("128x320") == (128, 320) and flags.size("64X96") == (64, 96)
    with pytest.raises(argparse.ArgumentTypeError, match="expected HxW such as 128x320, got '12'"):
        flags.size("12")


def _weights_helps(parser: argparse.ArgumentParser) -> dict[str, str]:
    """prog -> the --weights help of `parser` and of each of its subcommands."""
    helps = {}
    for action in parser._actions:
        if "--weights" in action.option_strings:
            helps[parser.prog] = action.help
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                helps.update(_weights_helps(sub))
    return helps


def test_weights_help_names_exactly_the_shipped_three():
    import re

    from mscv_viz.app import build_parser as app_parser
    from mscv_viz.cli import build_parser as mscv_parser
    from mscv_viz.inference import NAMED_WEIGHTS, UNTRAINED

    three = {*NAMED_WEIGHTS, UNTRAINED}
    assert three == {"mscvnet", "mscvnet-lite-thin", "untrained"}
    helps = {**_weights_helps(mscv_parser()), **_weights_helps(app_parser())}
    assert {"mscv predict", "mscv eval", "app.py"} <= set(helps)
    for prog, text in helps.items():
        named = set(re.findall(r"'([a-z][\w-]*)'", text))
        assert named <= three, (prog, named - three)  # a retired name offered nowhere
        if text == flags.WEIGHTS_HELP:
            assert named == three, prog
    assert helps["mscv predict"] == helps["app.py"] == flags.WEIGHTS_HELP
    assert set(re.findall(r"'([a-z][\w-]*)'", mscv_parser().format_help())) == three  # mscv --help too

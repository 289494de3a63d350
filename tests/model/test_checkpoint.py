from dataclasses import replace
from pathlib import Path

import pytest
import torch

from mscv_viz.config import PRESETS, MSCVConfig
from mscv_viz.errors import CheckpointError, InputError
from mscv_viz.model.checkpoint import model_from_checkpoint, read_checkpoint, save_checkpoint
from mscv_viz.model.mscvnet import MSCVNet
from mscv_viz.model.traditional import Normalisation

from .test_mscvnet import small


def test_round_trip_fp32_and_fp16(tmp_path):
    model = MSCVNet(small("mscvnet-fast")).eval()
    x = torch.rand(1, 3, 32, 64)
    for half in (False, True):
        path = save_checkpoint(tmp_path / f"m{half}.pt", model, provenance={"steps": 3}, half=half)
        loaded, payload = model_from_checkpoint(path)
        assert payload["provenance"]["steps"] == 3 and loaded.config == model.config
        with torch.no_grad():
            a, b = model(x, x).disparity, loaded(x, x).disparity
        assert (a - b).abs().max() < (0.05 if half else 1e-6)
    assert not list(tmp_path.glob("*.tmp"))


def test_corrupt_and_foreign_files(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        read_checkpoint(bad)
    torch.save({"hello": 1}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="not an mscv_viz checkpoint"):
        read_checkpoint(tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match="not found"):
        read_checkpoint(tmp_path / "missing.pt")


def test_other_configuration_names_the_keys(tmp_path):
    path = save_checkpoint(tmp_path / "m.pt", MSCVNet(small()))
    with pytest.raises(CheckpointError, match="head"):
        model_from_checkpoint(path, config=replace(small(), head="soft_argmin"))
    payload = torch.load(path, weights_only=False)
    payload["config"]["num_hourglass"] = 1
    torch.save(payload, tmp_path / "edited.pt")
    with pytest.raises(CheckpointError, match="do not fit.*unexpected"):
        model_from_checkpoint(tmp_path / "edited.pt")


def test_paper_config_is_default_shape():
    assert PRESETS["mscvnet"].head == "regression" and PRESETS["mscvnet"].norm == "batch"


def test_untrained_weights_are_the_same_every_time_and_leave_the_global_rng_alone():
    import warnings

    from mscv_viz.inference import load_model

    torch.manual_seed(123)
    expect_next = torch.rand(1)
    torch.manual_seed(123)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the loud "UNTRAINED" warning
        first, second = load_model("untrained"), load_model("untrained")
    assert torch.equal(torch.rand(1), expect_next)
    for (name, a), b in zip(first.state_dict().items(), second.state_dict().values()):
        assert torch.equal(a, b), name


SHIPPED = sorted(Path(__file__).resolve().parents[2].glob("mscv_viz/weights/*.pt"))
RUNS = sorted(Path(__file__).resolve().parents[2].glob("checkpoints/*/last.pt"))


@pytest.mark.parametrize("path", SHIPPED + RUNS, ids=lambda p: f"{p.parent.name}/{p.name}")
def test_every_shipped_weight_file_loads_strictly_into_the_plain_model(path):
    # The state-dict keys are the model's contract with these files: a renamed or added
    # parameter breaks them. Loaded into the plain model (no acceleration), strict=True.
    payload = read_checkpoint(path)
    model = MSCVNet(MSCVConfig.from_dict(payload["config"]), Normalisation(**payload["normalisation"]))
    model.load_state_dict(payload["state_dict"], strict=True)


def test_the_shipped_weights_are_the_two_networks_a_user_chooses_between():
    assert {p.name for p in SHIPPED} == {"mscvnet.pt", "mscvnet-lite-thin.pt"}


def test_a_run_state_slimmed_to_its_model_starts_a_run_and_loads_strictly(tmp_path):
    # How checkpoints/fullself2/last.pt was slimmed (checkpoints/README.md): the model in fp32, the
    # step and training config moved to the provenance, Adam's moments and the RNG states dropped.
    from mscv_viz.train.trainer import train

    from ..train.test_trainer import TINY, _digest

    full = train(TINY, tmp_path / "full", progress=False, steps=2)
    payload = torch.load(full, weights_only=False)
    training = payload.pop("training")
    payload["provenance"].update(step=training["step"], train_config=training["train_config"])
    slim = tmp_path / "slim.pt"
    torch.save(payload, slim)
    assert slim.stat().st_size < 0.6 * full.stat().st_size
    model_from_checkpoint(slim)  # strict: every key
    assert {v.dtype for v in read_checkpoint(slim)["state_dict"].values()} == {torch.float32}  # as trained
    started = train(replace(TINY, init_from=str(slim), lr=0.0), tmp_path / "next", progress=False, steps=1)
    assert _digest(started) == _digest(slim) == _digest(full)  # lr 0: the weights it started from
    resumable = tmp_path / "resume"
    resumable.mkdir()
    (resumable / "last.pt").write_bytes(slim.read_bytes())
    with pytest.raises(InputError, match="without a training state .* start a new run from it with --init-from"):
        train(TINY, resumable, resume=True, progress=False)  # a one-line refusal, not a KeyError


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_every_shipped_weight_file_reads_out_edges(path):
    # The mode read-out and edge-aware up-sampling are the shipped default (docs/runs.md); a file
    # re-shipped without them would quietly score worse.
    config = MSCVConfig.from_dict(read_checkpoint(path)["config"])
    assert (config.readout, config.upsample) == ("mode", "edge_aware")
    assert config.head_window == "guided"  # the full and the light network aggregate with guided windows


def test_checkpoints_saved_before_the_readout_fields_load_with_the_training_path():
    payload = read_checkpoint(SHIPPED[0])
    for key in ("readout", "upsample"):
        del payload["config"][key]
    config = MSCVConfig.from_dict(payload["config"])
    assert (config.readout, config.upsample) == ("soft_argmin", "bilinear")


def test_parameter_free_fields_are_replaced_at_load_and_nothing_else():
    default = next(p for p in SHIPPED if p.name == "mscvnet.pt")  # guided windows, mode read-out
    model, _ = model_from_checkpoint(default, overrides={"head_window": "box", "readout": "soft_argmin"})
    assert (model.config.head_window, model.config.readout, model.head.window) == ("box", "soft_argmin", "box")
    with pytest.raises(ValueError, match="not parameter-free"):
        model_from_checkpoint(default, overrides={"max_disp": 96})

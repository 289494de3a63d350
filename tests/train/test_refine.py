import numpy as np
import pytest
import torch

from mscv_viz.inference import load_model, predict
from mscv_viz.model.checkpoint import read_checkpoint, save_checkpoint
from mscv_viz.model.mscvnet import MSCVNet
from mscv_viz.train.refine import BasePair, RefinementConfig, refinement_loss, sample_crops, train_refinement

from ..model.test_mscvnet import small


@pytest.fixture
def base_weights(tmp_path):
    torch.manual_seed(0)
    path = tmp_path / "base.pt"
    save_checkpoint(path, MSCVNet(small("mscvnet-lite-thin")))
    return path


def _manifest(tmp_path, n=2):
    from mscv_viz.io.images import write_png

    rng = np.random.default_rng(0)
    rows = ["left,right"]
    for i in range(n):
        left = rng.integers(0, 255, (64, 112, 3), dtype=np.uint8)
        write_png(tmp_path / f"l{i}.png", left)
        write_png(tmp_path / f"r{i}.png", np.roll(left, -3, axis=1))
        rows.append(f"l{i}.png,r{i}.png")
    (tmp_path / "pairs.csv").write_text("\n".join(rows) + "\n")
    return str(tmp_path / "pairs.csv")


@pytest.mark.parametrize("grid", [2, 4])
def test_train_writes_a_network_with_its_refinement_and_resumes(tmp_path, base_weights, grid):
    cfg = RefinementConfig(
        weights=str(base_weights), unlabeled=(_manifest(tmp_path),), steps=4, batch_size=2, crop=(32, 64),
        procedural_scenes=2, procedural_size=(64, 128), checkpoint_every=2, lr_warmup_steps=1, grid=grid,
    )  # fmt: skip
    last = train_refinement(cfg, tmp_path / "run", progress=False)
    payload = read_checkpoint(last)
    assert payload["training"]["step"] == 4 and payload["config"]["refinement"] is True
    assert payload["config"]["refinement_grid"] == grid
    assert any(k.startswith("refine.") for k in payload["state_dict"])
    model = load_model(last)  # loads like any shipped file, strictly
    assert model.config.refinement
    image = np.random.default_rng(1).integers(0, 255, (48, 80, 3), dtype=np.uint8)
    assert np.isfinite(predict(image, image, model)).all()
    # the frozen part is the base's, bit for bit
    base = read_checkpoint(base_weights)["state_dict"]
    assert all(torch.equal(payload["state_dict"][k].float(), v.float()) for k, v in base.items())
    # a resumed run continues from its step and config
    again = train_refinement(RefinementConfig(weights=str(base_weights), steps=6), tmp_path / "run", resume=True,
                             progress=False)  # fmt: skip
    assert read_checkpoint(again)["training"]["step"] == 4  # the saved config (4 steps) rules


def test_a_refined_network_trains_its_stage_over_its_own_base(tmp_path, base_weights):
    from dataclasses import replace

    from mscv_viz.train.refine import base_read_out, refined_network, unrefined_network

    cfg = RefinementConfig(weights=str(base_weights), steps=1, batch_size=1, crop=(32, 64), procedural_scenes=1,
                           procedural_size=(64, 128), lr_warmup_steps=0)  # fmt: skip
    last = train_refinement(cfg, tmp_path / "run", progress=False)
    stage = {k: v for k, v in read_checkpoint(last)["state_dict"].items() if k.startswith("refine.")}
    assert stage["refine.out.weight"].any()  # one step moved it off zero
    # the same grid and width: the stage goes on from where it is (0 steps: the stage as it was)
    again = train_refinement(replace(cfg, weights=str(last), steps=0), tmp_path / "again", progress=False)
    assert all(torch.equal(read_checkpoint(again)["state_dict"][k], v) for k, v in stage.items())
    # another width: a fresh stage (its last convolution zero)
    wider = train_refinement(replace(cfg, weights=str(last), steps=0, channels=8), tmp_path / "wider", progress=False)
    assert not read_checkpoint(wider)["state_dict"]["refine.out.weight"].any()
    # what it corrects is the base's disparity, without the stage
    left = np.random.default_rng(2).integers(0, 255, (48, 80, 3), dtype=np.uint8)
    right = np.roll(left, -3, axis=1)
    base = unrefined_network(refined_network(str(last)))
    assert not base.config.refinement
    expected = base_read_out(load_model(base_weights), left, right)[0]
    np.testing.assert_array_equal(base_read_out(base, left, right)[0], expected)


def test_crops_and_loss_count_only_checked_pixels():
    rng = np.random.default_rng(0)
    left = rng.integers(0, 255, (40, 70, 3), dtype=np.uint8)
    consistent = np.ones((40, 70), bool)
    consistent[:, :35] = False
    truth = np.full((40, 70), 5.0, np.float32)
    pair = BasePair(left, left, truth + 1.0, consistent, truth)
    batch = sample_crops([pair], 3, (48, 64), rng)  # larger than the pair: padded, the pad not counted
    assert batch["left"].shape == (3, 3, 48, 64) and batch["left"].max() <= 1.0
    assert torch.isnan(batch["truth"][:, :, 40:]).all() and not batch["consistent"][:, :, 40:].any()
    from mscv_viz.model.refinement import SubpixelRefinement

    loss, terms = refinement_loss(SubpixelRefinement(), batch, torch.zeros(3, dtype=torch.bool), RefinementConfig())
    assert terms["base_epe"] == pytest.approx(1.0)  # only checked pixels with truth: every one 1 px off
    assert loss.item() == pytest.approx(0.5, abs=1e-4)  # smooth-L1 of a 1 px error


def test_a_trained_refinement_is_put_on_another_network(tmp_path, base_weights):
    cfg = RefinementConfig(weights=str(base_weights), steps=2, batch_size=1, crop=(32, 64), procedural_scenes=1,
                           procedural_size=(64, 128), lr_warmup_steps=1)  # fmt: skip
    trained = train_refinement(cfg, tmp_path / "run", progress=False)
    torch.manual_seed(5)
    other = tmp_path / "other.pt"
    save_checkpoint(other, MSCVNet(small("mscvnet-fast-context")))
    grafted = train_refinement(RefinementConfig(weights=str(other), init_from=str(trained), steps=0),
                               tmp_path / "grafted", progress=False)  # fmt: skip
    state, source = read_checkpoint(grafted)["state_dict"], read_checkpoint(trained)["state_dict"]
    stage = [k for k in source if k.startswith("refine.")]
    assert stage and all(torch.equal(state[k], source[k]) for k in stage)
    assert all(torch.equal(state[k], v) for k, v in read_checkpoint(other)["state_dict"].items())
    assert load_model(grafted).config.refinement


def test_the_photometric_term_can_skip_depth_steps():
    from mscv_viz.train.refine import near_disparity_steps

    d = torch.zeros(1, 1, 8, 16)
    d[..., 8:] = 5.0  # one step between columns 7 and 8
    near = near_disparity_steps(d, 1.0)[0, 0]
    assert near[:, 5:11].all() and not near[:, :5].any() and not near[:, 11:].any()
    assert not near_disparity_steps(d, 6.0).any()  # a 5 px step is no step past 6
    # a slanted surface (0.5 px a pixel) is no step
    assert not near_disparity_steps(torch.arange(16.0).view(1, 1, 1, 16).expand(1, 1, 8, 16) * 0.5, 1.0).any()

"""Training: exact resume after SIGKILL, DDP with two CPU processes, the recipes and the loss switch."""

import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from mscv_viz.config import PRESETS, preset
from mscv_viz.model.checkpoint import model_from_checkpoint, read_checkpoint
from mscv_viz.train.recipe import RECIPES, TrainConfig, learning_rate, recipe
from mscv_viz.train.trainer import train, weights_digest

REPO = Path(__file__).resolve().parents[2]
TINY = TrainConfig(
    name="tiny",
    steps=200,
    batch_size=2,
    crop=(32, 64),
    lr=1e-3,
    lr_schedule="constant",
    lr_warmup_steps=0,
    loss_warmup_steps=3,
    precision="fp32",
    num_workers=0,
    checkpoint_every=2,
    validate_every=0,
    log_every=1,
    threads=1,
    model_overrides={
        "max_disp": 32,
        "feature_channels": [8, 8, 8, 8],
        "guidance_channels": [32, 8, 8, 8],
        "hourglass_channels": [8, 8, 8, 8],
    },
)


def _digest(path: Path) -> str:
    model, _ = model_from_checkpoint(path)
    return weights_digest(model)


def test_sigkill_then_resume_matches_uninterrupted(tmp_path):
    reference = train(TINY, tmp_path / "ref", progress=False, steps=10)
    # The child stalls for a minute after writing the step-4 checkpoint, so the kill lands
    # mid-run however fast or slow this machine is (polling alone raced a fast run to step 10).
    script = (
        "import time\n"
        "import mscv_viz.train.trainer as t\n"
        "from mscv_viz.train.recipe import TrainConfig\n"
        "save = t.save_checkpoint\n"
        "def stalling(path, *a, training=None, **k):\n"
        "    out = save(path, *a, training=training, **k)\n"
        "    if training and training['step'] == 4 and str(path).endswith('last.pt'):\n"
        "        time.sleep(60)\n"
        "    return out\n"
        "t.save_checkpoint = stalling\n"
        f"t.train(TrainConfig.from_dict({TINY.to_dict()!r}), {str(tmp_path / 'run')!r}, progress=False)\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", script], cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    last, step = tmp_path / "run" / "last.pt", 0
    deadline = time.time() + 120
    while time.time() < deadline and step < 4:
        if last.is_file():
            step = read_checkpoint(last)["training"]["step"]
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert step == 4, f"checkpoint at step {step}: the run was not interrupted where it stalled"
    resumed = train(TINY, tmp_path / "run", resume=True, progress=False, steps=10)
    assert read_checkpoint(resumed)["training"]["step"] == 10
    assert _digest(resumed) == _digest(reference)


def test_ddp_two_cpu_processes_end_identical(tmp_path):
    script = REPO / "tests" / "train" / "ddp_entry.py"
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(REPO))
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", str(script)]
    proc = subprocess.Popen(
        [*cmd, str(tmp_path / "ddp")],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        _, stderr = proc.communicate(timeout=240)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # the launcher and both ranks
        proc.communicate()
        raise
    assert proc.returncode == 0, stderr[-2000:]
    payload = read_checkpoint(tmp_path / "ddp" / "last.pt")
    digests = payload["provenance"]["ddp_rank_digests"]
    assert len(digests) == 2 and digests[0] == digests[1]
    assert payload["training"]["step"] == 3


def test_loss_switches_from_smooth_l1_to_paper(tmp_path):
    from mscv_viz.train.trainer import compute_loss

    pred, gt = torch.full((1, 1, 4, 4), 10.0), torch.full((1, 1, 4, 4), 14.0)
    assert compute_loss(TINY, 0, pred, gt)[1] == "smooth_l1"
    loss, name = compute_loss(TINY, 3, pred, gt)
    assert name == "paper" and abs(float(loss) - 4**0.125) < 1e-6


def test_recipes_match_the_paper():
    sf, kitti = RECIPES["sceneflow"], RECIPES["kitti-finetune"]
    assert (sf.batch_size, sf.lr, sf.steps, sf.model_preset) == (4, 1e-4, 500_000, "mscvnet")
    assert learning_rate(kitti, 99_999) == 1e-4 and learning_rate(kitti, 100_000) == 1e-5 and kitti.steps == 150_000
    assert RECIPES["kitti-final"].lr == 2e-5
    cpu = recipe("synthetic-cpu", steps=7)
    assert cpu.steps == 7 and cpu.data == "procedural"
    warm = replace(RECIPES["synthetic-cpu"], lr_warmup_steps=10)
    assert learning_rate(warm, 0) < learning_rate(warm, 9) <= warm.lr
    assert learning_rate(warm, warm.steps) == pytest.approx(warm.lr_min)
    with pytest.raises(ValueError, match="unknown recipe"):
        recipe("nope")


def test_init_from_starts_with_those_weights(tmp_path):
    first = train(TINY, tmp_path / "a", progress=False, steps=2)
    cfg = replace(TINY, init_from=str(first), lr=0.0)  # lr 0: the weights must stay those of `first`
    second = train(cfg, tmp_path / "b", progress=False, steps=1)
    assert _digest(second) == _digest(first)
    assert read_checkpoint(second)["training"]["step"] == 1


def test_a_run_without_progress_bar_prints_a_line_every_ten_log_intervals(tmp_path, capsys):
    train(TINY, tmp_path / "run", progress=False, steps=10)  # log_every 1: lines at steps 10 (and the end)
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("tiny: step")]
    assert lines and lines[-1].startswith("tiny: step 10/10 loss ") and "samples/s" in lines[-1]


def test_procedural_overrides_reach_the_generator():
    from mscv_viz.train.trainer import build_training_data

    data, _ = build_training_data(replace(TINY, procedural={"low_texture_prob": 1.0, "max_disparity": 40.0}))
    assert data.config.low_texture_prob == 1.0 and data.config.max_disparity == 40
    assert isinstance(data.config.max_disparity, int) and (data.config.height, data.config.width) == TINY.crop
    assert float(data[0]["disparity"].max()) < 40
    assert RECIPES["synthetic-cpu"].procedural == {"low_texture_prob": 0.3, "wide_prob": 0.1}
    with pytest.raises(ValueError, match="no field nope"):
        build_training_data(replace(TINY, procedural={"nope": 1.0}))
    with pytest.raises(ValueError, match="gain takes 2 numbers"):
        build_training_data(replace(TINY, procedural={"gain": 1.0}))
    with pytest.raises(ValueError, match="blur_prob takes one number"):
        build_training_data(replace(TINY, procedural={"blur_prob": (0.1, 0.2)}))
    with pytest.raises(ValueError, match="not a .low, high. range"):
        build_training_data(replace(TINY, procedural={"object_radius": (0.5, 0.1)}))
    # A range, as the command line gives it (floats) and as a checkpoint's JSON gives it back (a list).
    for radius in ((0.3, 1.2), [0.3, 1.2]):
        data, _ = build_training_data(replace(TINY, procedural={"object_radius": radius, "num_objects": (2.0, 3.0)}))
        assert data.config.object_radius == (0.3, 1.2) and data.config.num_objects == (2, 3)
        assert isinstance(data.config.num_objects[0], int)


def test_procedural_flag_parses_and_merges_with_the_recipe(monkeypatch, tmp_path):
    import mscv_viz.train.trainer as trainer
    from mscv_viz.cli import main

    seen = {}
    monkeypatch.setattr(trainer, "train", lambda cfg, out, **kw: seen.setdefault("cfg", cfg) and out)
    assert main(["train", "--out", str(tmp_path), "--procedural", "blur_prob=0.5"]) == 0
    assert seen["cfg"].procedural == {"low_texture_prob": 0.3, "wide_prob": 0.1, "blur_prob": 0.5}
    seen.clear()
    assert main(["train", "--out", str(tmp_path), "--procedural", "object_radius=0.04,1.2"]) == 0
    assert seen["cfg"].procedural["object_radius"] == (0.04, 1.2)
    assert seen["cfg"].ignore_out_of_view
    seen.clear()
    assert main(["train", "--out", str(tmp_path), "--out-of-view", "include"]) == 0
    assert not seen["cfg"].ignore_out_of_view
    for bad in ("blur_prob", "object_radius=0.1,x"):
        with pytest.raises(SystemExit):
            main(["train", "--out", str(tmp_path), "--procedural", bad])


def test_out_of_view_pixels_leave_the_loss():
    from mscv_viz.train.trainer import out_of_view_as_invalid

    gt = torch.tensor([[[[0.0, 3.0, 1.5, 2.0]]]])  # x = 0, 1, 2, 3
    out = out_of_view_as_invalid(gt)
    assert torch.equal(torch.isnan(out), torch.tensor([[[[False, True, False, False]]]]))


def _norm_tensors(path: Path) -> tuple[dict, dict]:
    state = read_checkpoint(path)["state_dict"]
    stats = {k: v for k, v in state.items() if k.endswith(("running_mean", "running_var"))}
    affine = {
        k[: -len("running_mean")] + "weight": state[k[: -len("running_mean")] + "weight"]
        for k in stats
        if k.endswith("running_mean")
    }
    return stats, affine


def test_frozen_norm_keeps_batchnorm_statistics_and_trains_its_affine(tmp_path):
    bn = replace(TINY, model_preset="mscvnet-fast-bn")
    start = train(bn, tmp_path / "start", progress=False, steps=1)
    stats0, affine0 = _norm_tensors(start)
    assert stats0
    frozen = train(replace(bn, init_from=str(start), frozen_norm=True), tmp_path / "frozen", progress=False, steps=3)
    free = train(replace(bn, init_from=str(start)), tmp_path / "free", progress=False, steps=3)
    stats_frozen, affine_frozen = _norm_tensors(frozen)
    stats_free, _ = _norm_tensors(free)
    assert all(torch.equal(stats_frozen[k], stats0[k]) for k in stats0)
    assert any(not torch.equal(stats_free[k], stats0[k]) for k in stats0)  # the control: batch statistics move
    assert any(not torch.equal(affine_frozen[k], affine0[k]) for k in affine0)
    with pytest.raises(ValueError, match="no BatchNorm"):
        train(replace(TINY, frozen_norm=True), tmp_path / "gn", progress=False, steps=1)


def test_a_student_learns_its_teachers_disparity(tmp_path):
    from mscv_viz.train.procedural import ProceduralStereoConfig, generate_batch

    student0 = train(TINY, tmp_path / "student", progress=False, steps=1)
    teacher = train(replace(TINY, seed=7), tmp_path / "teacher", progress=False, steps=6)
    start = replace(TINY, init_from=str(student0))
    distilled = train(replace(start, teacher=str(teacher)), tmp_path / "distil", progress=False, steps=40)
    control = train(start, tmp_path / "control", progress=False, steps=40)  # the ground truth instead
    batch = generate_batch(2, torch.Generator().manual_seed(123), ProceduralStereoConfig(height=32, width=64))

    def disparity(path: Path) -> torch.Tensor:
        model, _ = model_from_checkpoint(path)
        with torch.no_grad():
            return model.eval()(batch["left"], batch["right"]).disparity

    target = disparity(teacher)
    before, after, without = ((disparity(p) - target).abs().mean() for p in (student0, distilled, control))
    assert after < before and after < 0.6 * without, (before, after, without)  # measured 0.94, 0.78, 1.56


SAMPLE = REPO / "mscv_viz" / "samples" / "kitti2015" / "training"


def _unlabeled_manifest(tmp_path: Path) -> Path:
    """Two real pairs without ground truth: crops of the bundled KITTI pair, in a pairs.csv."""
    import cv2

    rows = ["left,right"]
    for k, x in enumerate((300, 700)):
        for view, sub in (("left", "image_2"), ("right", "image_3")):
            image = cv2.imread(str(SAMPLE / sub / "000000_10.png"))[150:246, x : x + 320]
            cv2.imwrite(str(tmp_path / f"{k}_{view}.png"), image)
        rows.append(f"{k}_left.png,{k}_right.png")
    (tmp_path / "pairs.csv").write_text("\n".join(rows) + "\n")
    return tmp_path / "pairs.csv"


def test_mixed_crops_are_a_pure_function_of_the_index(tmp_path):
    from mscv_viz.train.data import MixedCrops, ProceduralCrops, UnlabeledCrops
    from mscv_viz.train.trainer import open_unlabeled

    real = UnlabeledCrops([open_unlabeled(str(_unlabeled_manifest(tmp_path)))], (32, 64), 0, tmp_path / "cache")
    mixed = MixedCrops(ProceduralCrops((32, 64)), real, 0.5)
    flags = [mixed.is_real(i) for i in range(400)]
    assert 0.4 < sum(flags) / 400 < 0.6
    i = flags.index(True)
    a, b = mixed[i], mixed[i]
    assert float(a["real"]) == 1.0 and torch.equal(a["left"], b["left"])
    assert torch.equal(torch.isnan(a["disparity"]), torch.isnan(b["disparity"]))
    assert len(list((tmp_path / "cache").glob("proxy-*.npy"))) == 1  # cached once per pair seen
    assert float(mixed[flags.index(False)]["real"]) == 0.0
    with pytest.raises(ValueError, match="real_fraction"):
        MixedCrops(ProceduralCrops((32, 64)), real, 0.0)


def test_training_loss_has_every_term_and_trains_the_features():
    from mscv_viz.model.mscvnet import MSCVNet
    from mscv_viz.train.trainer import training_loss

    cfg = replace(TINY, volume_loss_weight=0.5)
    model = MSCVNet(replace(RECIPE_MODEL, max_disp=32)).train()
    torch.manual_seed(0)
    left, right = torch.rand(2, 3, 32, 64), torch.rand(2, 3, 32, 64)
    target = torch.full((2, 1, 32, 64), 6.0)
    target[1, :, :, :20] = float("nan")  # a proxy label with holes
    out = model(left, right, return_stages=True)
    loss, terms = training_loss(cfg, 10, out, left, right, target, torch.tensor([0.0, 1.0]))
    assert {"loss/paper", "loss/proxy", "loss/photometric", "loss/smoothness", "loss/volume"} <= set(terms)
    loss.backward()
    unet = [p.grad for n, p in model.named_parameters() if n.startswith("features.")]
    assert all(g is not None for g in unet) and sum(float(g.abs().sum()) for g in unet) > 0


def test_the_head_cross_entropy_peaks_the_logits_at_the_target():
    from mscv_viz.model.mscvnet import MSCVNet
    from mscv_viz.ops.loss import volume_matching_loss
    from mscv_viz.train.trainer import training_loss

    model = MSCVNet(replace(RECIPE_MODEL, max_disp=32)).train()
    torch.manual_seed(0)
    left, right = torch.rand(2, 3, 32, 64), torch.rand(2, 3, 32, 64)
    target = torch.full((2, 1, 32, 64), 6.0)
    real = torch.zeros(2)
    out = model(left, right, return_stages=True)
    without, terms = training_loss(replace(TINY, head_ce_weight=0.0), 10, out, left, right, target, real)
    assert "loss/head_ce" not in terms
    loss, terms = training_loss(replace(TINY, head_ce_weight=0.2), 10, out, left, right, target, real)
    expect = volume_matching_loss(out.stages.logits_s2, target, 2)
    torch.testing.assert_close(loss - without, 0.2 * expect)
    assert terms["loss/head_ce"] == pytest.approx(float(expect))
    loss.backward()
    assert float(model.head.correction.weight.grad.abs().sum()) > 0


RECIPE_MODEL = replace(
    preset("mscvnet-fast"),
    feature_channels=(8, 8, 8, 8), guidance_channels=(32, 8, 8, 8), hourglass_channels=(8, 8, 8, 8),
)  # fmt: skip


def test_a_run_with_real_pairs_records_its_data_mix(tmp_path):
    manifest = _unlabeled_manifest(tmp_path)
    cfg = replace(
        TINY, unlabeled=(str(manifest),), real_fraction=0.5, volume_loss_weight=0.5, model_preset="mscvnet-fast"
    )
    last = train(cfg, tmp_path / "run", progress=False, steps=3)
    payload = read_checkpoint(last)
    prov = payload["provenance"]
    assert prov["steps"] == 3 and "real pairs without it" in prov["data"] and str(manifest) in prov["data"]
    assert "command" in prov and prov["wall_s"] > 0
    assert list(payload["training"]["train_config"]["unlabeled"]) == [str(manifest)]
    assert list((tmp_path / "run" / "proxy-cache").glob("proxy-*.npy"))


def test_lr_scales_and_reinit(tmp_path):
    from mscv_viz.model.mscvnet import MSCVNet
    from mscv_viz.train.trainer import parameter_groups

    cfg = replace(TINY, model_preset="mscvnet-fast", lr_scales={"features.": 5.0, "head.mix": 100.0})
    model = MSCVNet(replace(RECIPE_MODEL, max_disp=32))
    groups = {g["lr_scale"]: g["params"] for g in parameter_groups(model, cfg)}
    assert set(groups) == {1.0, 5.0, 100.0} and groups[100.0] == [model.head.mix]
    assert sum(len(v) for v in groups.values()) == len(list(model.parameters()))
    # init_from with reinit: the U-Net keeps its fresh weights, everything else is loaded.
    start = train(replace(cfg, lr_scales={}), tmp_path / "a", progress=False, steps=1)
    run = replace(cfg, init_from=str(start), reinit=("features.",), lr=0.0, lr_warmup_steps=0)
    last = train(run, tmp_path / "b", progress=False, steps=1)
    before, after = read_checkpoint(start)["state_dict"], read_checkpoint(last)["state_dict"]
    differs = {k for k in before if not torch.equal(before[k], after[k])}
    assert differs and all(k.startswith("features.") for k in differs)
    groups = read_checkpoint(last)["training"]["optimizer"]["param_groups"]
    assert sorted(g["lr_scale"] for g in groups) == [1.0, 5.0, 100.0]


@pytest.mark.parametrize("row", [name for name in PRESETS if name.startswith("table2-")])
def test_every_table2_row_trains_with_the_real_pair_objectives(row, tmp_path):
    """The same command trains each ablation of the paper's table 2 on procedural + real pairs
    (the volume loss applies where the row has correlation volumes)."""
    manifest = _unlabeled_manifest(tmp_path)
    cfg = replace(TINY, model_preset=row, unlabeled=(str(manifest),), real_fraction=0.5, volume_loss_weight=0.5,
                  batch_size=2)  # fmt: skip
    last = train(cfg, tmp_path / "run", progress=False, steps=2)
    assert read_checkpoint(last)["training"]["step"] == 2


def test_init_from_a_checkpoint_without_context_blocks_starts_them_fresh(tmp_path, caplog):
    first = train(TINY, tmp_path / "a", progress=False, steps=1)
    cfg = replace(TINY, init_from=str(first), model_preset="mscvnet-fast-context", lr=0.0)
    with caplog.at_level("INFO"):
        second = train(cfg, tmp_path / "b", progress=False, steps=1)
    assert "tensors of the pooled-context blocks start fresh" in caplog.text
    a, b = read_checkpoint(first)["state_dict"], read_checkpoint(second)["state_dict"]
    assert all(torch.equal(a[k].float(), b[k].float()) for k in a)  # lr 0: every loaded weight kept
    assert any(".context." in k for k in b)


def test_init_from_a_refined_network_starts_from_its_base(tmp_path, caplog):
    from mscv_viz.model.checkpoint import save_checkpoint
    from mscv_viz.model.mscvnet import MSCVNet

    first = train(TINY, tmp_path / "a", progress=False, steps=1)
    base, _ = model_from_checkpoint(first)
    refined = MSCVNet(replace(base.config, refinement=True), base.normalisation)
    refined.load_state_dict(base.state_dict(), strict=False)  # the stage's own tensors fresh
    save_checkpoint(tmp_path / "refined.pt", refined)
    with caplog.at_level("INFO"):
        second = train(
            replace(TINY, init_from=str(tmp_path / "refined.pt"), lr=0.0), tmp_path / "b", progress=False, steps=1
        )
    assert "its refinement stage left out" in caplog.text
    assert _digest(second) == _digest(first)  # lr 0: the base's weights, every one

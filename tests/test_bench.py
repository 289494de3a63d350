"""`mscv bench` prints every figure it promises (timings themselves are never asserted)."""

import json

import pytest
import torch

from mscv_viz.cli import main


def test_bench_small_size_reports_every_figure(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "--size", "64x256", "--repeats", "1", "--weights", "untrained", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "MSCVNet / SGBM" in text and "SGBM_3WAY" in text and "stages ms" in text and ".rrd" in text
    r = json.loads(out.read_text())
    row = r["sizes"][0]
    assert row["size"] == "64x256" and row["sgbm_s"] > 0 and row["ratio_fp32_vs_sgbm"] > 0
    assert 0 < row["mscvnet_fp32_fastest_s"] <= row["mscvnet_fp32_s"] and row["sgbm_fastest_s"] <= row["sgbm_s"]
    assert row["fastest_ratio_fp32_vs_sgbm"] == row["mscvnet_fp32_fastest_s"] / row["sgbm_fastest_s"]
    assert "fastest calls" in text
    # the default CPU network computes its census and AD costs inside traditional_net (no volumes kept)
    assert {"traditional_net", "unet_features", "correlation", "aggregation"} <= set(row["mscvnet_fp32_stages_s"])
    assert row["mscvnet_fp32_mean_abs_diff_px"] == 0.0
    assert row["mscvnet_half_scale_s"] > 0 and "input scale 0.5" in text
    assert [d["max_disp"] for d in r["disparities"]] == [96, 192]
    assert r["rerun"]["rrd_mb"] > 0 and r["rerun"]["log_next_s"] > 0 and r["rerun"]["inference_s"] > 0
    # Which path ran, and on what CPU.
    assert "vector features" in text and "native kernels" in text and "oneDNN conv+ReLU fusion" in text
    assert r["default_precision"] in ("fp32", "bf16") and isinstance(r["has_avx2"], bool)
    assert "GFLOP" in text and row["gflop"] > 0.1 and row["achieved_gflops_fp32"] > 0 and r["matmul_gflops_fp32"] > 0
    assert isinstance(r["native_kernels"], bool) and isinstance(r["onednn_conv_relu_fusion"], bool)


def test_bench_onnx_rows(tmp_path, capsys, monkeypatch):
    import pytest

    monkeypatch.setenv("MSCV_VIZ_CACHE", str(tmp_path / "cache"))  # a fresh export, never a cached one
    pytest.importorskip("onnxruntime")
    pytest.importorskip("onnxscript")
    from mscv_viz.config import PRESETS
    from mscv_viz.model.checkpoint import save_checkpoint
    from mscv_viz.model.mscvnet import MSCVNet

    ckpt = save_checkpoint(tmp_path / "w.pt", MSCVNet(PRESETS["mscvnet-fast"]))  # one set of weights for both
    out = tmp_path / "bench.json"
    assert (
        main(
            [
                "bench",
                "--size",
                "64x256",
                "--repeats",
                "1",
                "--weights",
                str(ckpt),
                "--no-rerun",
                "--method",
                "mscvnet-onnx",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    assert "ONNX Runtime" in capsys.readouterr().out
    row = json.loads(out.read_text())["sizes"][0]
    assert row["mscvnet_onnx_s"] > 0 and row["mscvnet_onnx_mean_abs_diff_px"] < 0.05
    assert len(list((tmp_path / "cache").glob("mscvnet-*.onnx"))) == 1


def test_bench_times_census_sgm_against_sgbm(tmp_path, capsys):
    out = tmp_path / "bench.json"
    args = ["bench", "--size", "64x256", "--repeats", "1", "--weights", "untrained", "--no-rerun"]
    assert main([*args, "--method", "census-sgm", "--json", str(out)]) == 0
    assert "census + 8-path SGM (--method census-sgm, one run)" in capsys.readouterr().out
    row = json.loads(out.read_text())["sizes"][0]
    assert row["census_sgm_s"] > 0 and row["ratio_census_sgm_vs_sgbm"] == row["census_sgm_s"] / row["sgbm_s"]


def test_bench_profile_accounts_for_the_whole_prediction(tmp_path, capsys):
    import pytest

    out = tmp_path / "bench.json"
    args = ["bench", "--size", "64x256", "--repeats", "2", "--weights", "untrained", "--no-rerun", "--profile"]
    assert main([*args, "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "by stages" in text and "by layers" in text and "| part | ms | share | GFLOP | MB moved |" in text
    r = json.loads(out.read_text())
    stages = {row["name"]: row for row in r["profile"]["stages"]}
    assert {"traditional", "features", "guidance", "hourglass1", "hourglass2", "head", "(rest)"} <= set(stages)
    gflop = r["sizes"][0]["gflop"]
    for what in ("stages", "layers"):  # every FLOP of the pass is in exactly one row
        assert sum(row["gflop"] for row in r["profile"][what]) == pytest.approx(gflop, rel=1e-6)
    assert all(row["seconds"] >= 0 for row in r["profile"]["layers"])
    assert stages["features"]["mbytes"] > 0 and stages["features"]["gflops"] > 0
    assert any(row["name"].startswith("features.") for row in r["profile"]["layers"])  # finer than stages


def test_bench_times_the_full_network_beside_the_default_lighter_one_on_a_cpu(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert main(["bench", "--size", "64x256", "--repeats", "1", "--no-rerun", "--json", str(out)]) == 0
    text = capsys.readouterr().out
    result = json.loads(out.read_text())
    row = result["sizes"][0]
    assert result["weights"].endswith("mscvnet-lite-thin.pt") and "MSCVNet below is" in text
    assert "--weights mscvnet," in text and row["ratio_full_vs_sgbm"] == row["mscvnet_full_s"] / row["sgbm_s"]
    assert 0 < row["gflop"] < 0.6 * row["full_gflop"]  # the point of it: well under the full network's arithmetic
    assert {"unet_features", "correlation", "aggregation", "head"} <= set(row["mscvnet_full_stages_s"])
    assert "mscvnet_lite_s" not in row


def test_an_operator_named_like_its_stage_is_not_counted_again():
    from torch.profiler import ProfilerActivity, profile, record_function

    from mscv_viz.bench import stage_seconds

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        with record_function("mscv::correlation"):  # the stage
            with record_function("mscv::correlation"):  # the operator of that name inside it
                torch.ones(1000).sum()
            with record_function("mscv::correlation_head"):
                torch.ones(1000).sum()
        with record_function("mscv::head"):
            torch.ones(10).sum()
    events = prof.events()
    outer = next(e for e in events if e.name == "mscv::correlation" and e.cpu_parent is None)
    got = stage_seconds(events)
    assert set(got) == {"correlation", "head"}
    assert got["correlation"] == pytest.approx(outer.cpu_time_total / 1e6)

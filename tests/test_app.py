"""app.py end to end: --no-serve writes a readable .rrd and a PLY; user errors exit 2 in one line."""

import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from rerun.chunk import RrdReader

import app
from mscv_viz.datasets import SAMPLE_ROOT

ROOT = Path(__file__).resolve().parents[1]


def test_no_serve_end_to_end(tmp_path):
    cmd = [
        sys.executable,
        str(ROOT / "app.py"),
        "--no-serve",
        "--weights",
        "untrained",
        "--crop",
        "96x256",
        "--rrd",
        "out.rrd",
        "--ply",
        "out.ply",
        "--pixel",
        "100,50",
        "--pixel",
        "200,60",
    ]
    run = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "wrote out.rrd" in run.stdout and "UNTRAINED" in run.stderr
    assert "): 000000_10 in " in run.stdout  # the console names the pair it wrote
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.ply", "out.rrd"]  # no temporary files left
    schema = RrdReader(str(tmp_path / "out.rrd")).store().schema()
    entities = set(schema.entity_paths())
    for name in ("census", "ad_u", "ad_v", "corr_s2", "corr_s4"):
        assert schema.column_for(f"/volumes/{name}", "Tensor:data").archetype == "rerun.archetypes.Tensor"
    assert {"/curves/pixel_0/census", "/curves/pixel_1/corr_s4", "/features/hourglass2_s2"} <= entities
    assert "/curves/pixel_2/census" not in entities  # exactly the two --pixel pixels
    ply = (tmp_path / "out.ply").read_bytes()
    assert ply.startswith(b"ply") and b"red" in ply[:400]


def test_all_pairs_of_a_dataset_on_the_frame_timeline(tmp_path, capsys):
    _two_pair_kitti(tmp_path)
    rrd = tmp_path / "all.rrd"
    args = [
        "--dataset",
        "kitti2015",
        "--root",
        str(tmp_path / "kitti"),
        "--all",
        "--method",
        "sgbm",
        "--crop",
        "64x256",
        "--no-serve",
        "--rrd",
        str(rrd),
        "--ply",
        str(tmp_path / "clouds"),
    ]
    (tmp_path / "clouds").mkdir()
    assert app.main(args) == 0
    assert sorted(p.name for p in (tmp_path / "clouds").iterdir()) == ["000000_10.ply", "000001_10.ply"]
    frames = set()
    for chunk in RrdReader(str(rrd)).stream():
        if str(chunk.entity_path) == "/input/left":
            rb = chunk.to_record_batch()
            frames.update(rb.column(rb.schema.get_field_index("frame")).to_pylist())
    assert frames == {0, 1}
    assert "projected size: 2 pairs" in capsys.readouterr().out


def test_a_recording_per_pair_and_volumes_for_chosen_pairs(tmp_path, capsys):
    _two_pair_kitti(tmp_path)
    args = ["--dataset", "kitti2015", "--root", str(tmp_path / "kitti"), "--all", "--method", "sgbm"]
    args += ["--crop", "64x256", "--no-serve", "--outputs", str(tmp_path / "out"), "--rrd-per-pair"]
    assert app.main([*args, "--volumes-for", "1"]) == 0
    files = sorted((tmp_path / "out" / "kitti2015").glob("*.rrd"))
    assert [p.name for p in files] == ["000000_10.rrd", "000001_10.rrd"]
    entities = [set(RrdReader(str(p)).store().schema().entity_paths()) for p in files]
    assert "/volumes/sgm_s2" not in entities[0] and "/volumes/sgm_s2" in entities[1]  # volumes for pair 1 only
    assert all("/metrics" in e for e in entities)


def test_compare_over_a_dataset(tmp_path, capsys, caplog):
    """--compare A,B --all: both methods under methods/<name>/, the comparison of each pair on the
    timeline, and the per-pair table logged and printed."""
    _two_pair_kitti(tmp_path)
    rrd = tmp_path / "compare.rrd"
    args = ["--dataset", "kitti2015", "--root", str(tmp_path / "kitti"), "--all", "--compare", "untrained,sgbm"]
    assert app.main([*args, "--crop", "64x256", "--no-volumes", "--no-serve", "--rrd", str(rrd)]) == 0
    out = capsys.readouterr().out
    assert "A = untrained, B = sgbm" in out and "000000_10 |" in out and "000001_10 |" in out
    warned = [r.getMessage() for r in caplog.records if "has no calibration" in r.getMessage()]
    assert len(warned) == len(set(warned)) == 2  # once a pair, not once a method
    frames: dict[str, set] = {}
    for chunk in RrdReader(str(rrd)).stream():
        path = str(chunk.entity_path)
        rb = chunk.to_record_batch()
        if "frame" in rb.schema.names:
            frames.setdefault(path, set()).update(rb.column(rb.schema.get_field_index("frame")).to_pylist())
        else:
            frames.setdefault(path, set())
    for path in ("/compare/who_is_right/classes", "/compare/scores/b_minus_a", "/methods/sgbm/disparity/prediction"):
        assert frames[path] == {0, 1}, path
    assert "/compare/pairs" in frames and "/methods/untrained/wta/census" in frames


def write_png(path: Path, h: int, w: int) -> Path:
    cv2.imwrite(str(path), np.zeros((h, w, 3), np.uint8))
    return path


@pytest.mark.parametrize(
    "args, message",
    [
        (["--left", "missing.png", "--right", "missing.png"], "missing.png: file not found"),
        (["--left", "L.png", "--right", "R.png"], "differ in size"),
        (["--left", "L.png"], "--left and --right go together"),
        (
            ["--method", "sgbm", "--crop", "64x128", "--pixel", "5000,1"],
            "--pixel 5000,1: outside the 128x64 image",
        ),
        (["--crop", "64x128", "--mask-row", "64"], "--mask-row 64: outside the image's rows 0..63"),
        (["--crop", "64x128", "--outputs", "/proc/nope"], "/proc/nope: cannot write outputs here"),
        (["--dataset", "kitti2015", "--root", "no/such/folder"], "no/such/folder"),
        (["--left", "L.png", "--right", "L.png", "--gt", "R.png"], "R.png"),
        (["--compare", "mscvnet,nope"], "'nope' is neither a method"),
        (["--compare", "sgbm"], "--compare takes two methods as A,B"),
        (["--compare", "sgbm,sgbm"], "A and B are the same"),
        (["--compare", "mscvnet-onnx,sgbm"], "app.py shows the stages of"),
        (["--compare", "mscvnet,sgbm", "--weights", "untrained"], "drop --weights"),
        (["--compare", "mscvnet,sgbm", "--rrd-per-pair"], "--rrd-per-pair is not supported with --compare"),
    ],
)
def test_user_errors_exit_2_with_one_line(args, message, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    write_png(tmp_path / "L.png", 32, 48)
    write_png(tmp_path / "R.png", 32, 40)
    assert app.main([*args, "--no-serve", "--rrd", str(tmp_path / "x.rrd")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and "Traceback" not in err[0], err
    assert not list(tmp_path.glob("*.rrd")) and not list(tmp_path.glob(".*"))


@pytest.mark.parametrize("args", [["--pixel", "abc"], ["--crop", "12"], ["--method", "nope"]])
def test_bad_flags_exit_2_with_one_line(args, capsys):
    with pytest.raises(SystemExit) as e:
        app.main(args)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("app.py: error:")


def test_debug_shows_the_traceback(tmp_path):
    from mscv_viz.errors import InputError

    with pytest.raises(InputError, match="file not found"):
        app.main(["--left", str(tmp_path / "a.png"), "--right", str(tmp_path / "b.png"), "--no-serve", "--debug"])


def test_ply_is_y_up(tmp_path):
    from mscv_viz.diagnostics.pointcloud import PointCloud
    from mscv_viz.sinks.open3d_sink import _open3d, export_cloud

    cloud = PointCloud(
        np.array([[1.0, 2.0, 10.0]], np.float32), np.zeros((1, 3), np.uint8), np.zeros(1, np.int64), (1, 1)
    )
    path, n = export_cloud(tmp_path / "c.ply", cloud)
    xyz = np.asarray(_open3d().io.read_point_cloud(str(path)).points)
    np.testing.assert_allclose(xyz, [[1.0, -2.0, -10.0]])  # camera RDF -> x right, y up, z towards the viewer


def test_both_serving_modes_announce_servers_alike(capsys):
    from types import SimpleNamespace

    from mscv_viz.app import _announce_servers

    rerun = SimpleNamespace(web_url="http://h:9090", web_port=9090, grpc_port=9876)
    viser = SimpleNamespace(port=8081, url="http://h:8081")
    _announce_servers(SimpleNamespace(viser_port=8080, host="0.0.0.0"), rerun, viser)
    out = capsys.readouterr().out
    assert "port 8080 is in use: Viser uses port 8081" in out and "Viser 3D scene:   http://h:8081" in out
    assert "Rerun web viewer: http://h:9090" in out and "listen on 0.0.0.0" in out
    _announce_servers(SimpleNamespace(viser_port=8081, host="127.0.0.1"), rerun, viser)
    out = capsys.readouterr().out
    assert "in use" not in out and "listen on" not in out and "Viser 3D scene" in out


def test_the_projected_size_holds_what_is_written_and_the_timings_say_what_they_timed(tmp_path, capsys):
    """--all projected 18 bytes a pixel and left the clouds out ("~0.05 GB", 71 MB written): the
    range now holds the file; and under --no-volumes the summary names the volume views it timed
    and says no volume was logged (it read "volumes 2.2 s")."""
    import re

    _two_pair_kitti(tmp_path)
    rrd = tmp_path / "all.rrd"
    args = ["--dataset", "kitti2015", "--root", str(tmp_path / "kitti"), "--all", "--method", "sgbm"]
    assert app.main([*args, "--crop", "256x768", "--no-serve", "--no-volumes", "--rrd", str(rrd)]) == 0
    out = capsys.readouterr().out
    low, high = (float(v) * 1e6 for v in re.search(r"= (\d+)-(\d+) MB", out).groups())
    assert low <= rrd.stat().st_size <= high, (low, rrd.stat().st_size, high)
    summary = next(line for line in out.splitlines() if line.startswith("wrote "))
    assert "volume views" in summary and "volumes not logged" in summary


def test_the_range_flag_and_a_left_right_pair_name_reach_the_pipeline(tmp_path):
    from mscv_viz.app import _one_pair, build_parser, viewer_options

    scene = tmp_path / "teddy"
    scene.mkdir()
    image = np.random.default_rng(0).integers(0, 255, (32, 48, 3), dtype=np.uint8)
    for name in ("im2.png", "im6.png"):
        cv2.imwrite(str(scene / name), image)
    args = build_parser().parse_args(
        ["--left", str(scene / "im2.png"), "--right", str(scene / "im6.png"), "--max-disparity", "250"]
    )
    assert viewer_options(args).max_disparity == 250
    assert _one_pair(args).name == "teddy"  # the folder, not the view's stem "im2"
    assert viewer_options(build_parser().parse_args([])).max_disparity is None  # each pair's ndisp


def _two_pair_kitti(tmp_path: Path) -> Path:
    """tmp_path/kitti: a KITTI 2015 layout of two pairs, each the bundled sample."""
    root = tmp_path / "kitti" / "training"
    for folder in ("image_2", "image_3", "disp_occ_0"):
        (root / folder).mkdir(parents=True)
        for name in ("000000_10.png", "000001_10.png"):
            shutil.copy(SAMPLE_ROOT / folder / "000000_10.png", root / folder / name)
    return tmp_path / "kitti"

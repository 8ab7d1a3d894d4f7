"""scripts/grasp_table.py end to end on a generated dataset: the four rows of a target
planned, simulated and written, a rerun resuming without planning again, the table's
rates and standard errors, and bad options refused."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
BINARY = ROOT / "target" / "release" / "godeform"
sys.path.insert(0, str(ROOT / "scripts"))
import grasp_table  # noqa: E402


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    if not BINARY.exists():
        pytest.skip(f"{BINARY} is not built (bash scripts/setup.sh builds it)")
    root = tmp_path_factory.mktemp("grasp-table") / "data"
    args = ["dataset", "generate", root, "--shapes-per-category", "2", "--templates", "1", "--unseen-templates", "1",
            "--unseen-targets", "1", "--resolution", "128", "--views", "2", "--points", "1024", "--seed", "7", "-q"]
    out = subprocess.run([str(BINARY), *map(str, args)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return root


def test_one_target_gets_four_rows_simulated_and_a_rerun_resumes(data, capsys):
    out = data / "eval" / "hand_grasps.jsonl"
    assert grasp_table.main([str(data), "--categories", "lotion_pump", "--targets", "1", "--format", "json", "-q"]) == 0
    rows = json.loads(capsys.readouterr().out)
    records = [json.loads(line) for line in out.read_text().splitlines()]
    assert sorted(r["row"] for r in records) == sorted(grasp_table.ROWS)
    assert len({r["target"] for r in records}) == 1 and len({r["seed"] for r in records}) == 1
    for r in records:
        assert isinstance(r["success"], bool) and r["penetration"] >= 0 and r["seconds"] > 0
        assert r["agreement"] is None or 0 <= r["agreement"] <= 1
        # A grasp that holds went through all six pulls; one that slips stopped early.
        assert len(r["moved"]) == 6 or not r["success"]
    assert {(r["category"], r["row"]) for r in rows} == {(c, w) for c in ("lotion_pump", "all") for w in grasp_table.ROWS}
    assert (data / "eval" / "hand_grasp_pieces").is_dir()
    # A rerun plans nothing again.
    before = out.read_text()
    assert grasp_table.main([str(data), "--categories", "lotion_pump", "--targets", "1", "-q"]) == 0
    assert out.read_text() == before and "| all | truth | 1 |" in capsys.readouterr().out


def test_the_depth_cloud_lies_on_the_shape_it_saw(data):
    import godeform

    folder = next(p for p in sorted((data / "shapes").glob("*/*")) if (p / "views" / "00" / "depth.png").exists())
    cloud = grasp_table.depth_cloud(folder / "views" / "00")
    mesh = godeform.read_mesh(str(folder / "mesh.ply"))
    surface, _, _ = godeform.sample_surface(mesh["vertices"], mesh["faces"], 50000, seed=0)
    assert cloud.dtype == np.float32 and cloud.shape[1] == 3 and len(cloud) > 100
    # Every covered pixel's point is on the surface, within the samples' spacing (about
    # 3 mm on a shape of diagonal 1) and the depth PNG's 0.1 mm steps.
    _, sq = godeform.KdTree(np.ascontiguousarray(surface, np.float32)).knn(cloud, 1)
    assert np.sqrt(sq.max()) < 0.008, np.sqrt(sq.max())


def test_the_table_counts_rates_and_their_standard_errors():
    records = [{"category": "mug", "row": "truth", "success": s, "penetration": p, "agreement": 1.0, "seconds": 2.0}
               for s, p in [(True, 0.001), (True, 0.009), (False, 0.0), (False, 0.002)]]
    [row] = [r for r in grasp_table.table(records) if r["category"] == "mug"]
    assert row["n"] == 4 and row["success"] == 0.5 and row["clean"] == 0.25
    np.testing.assert_allclose([row["se"], row["clean_se"]], [np.sqrt(0.25 / 4), np.sqrt(0.25 * 0.75 / 4)])
    np.testing.assert_allclose(row["penetration_mm"], 3.0)


def test_bad_options_are_refused(data, capsys):
    for args, why in [(["--categories", "chair"], "no held part known"), (["--targets", "0"], "at least 1")]:
        with pytest.raises(SystemExit):
            grasp_table.main([str(data), *args])
        assert why in capsys.readouterr().err


def test_a_linked_eval_folder_leading_out_of_the_dataset_is_refused(tmp_path, capsys):
    data, outside = tmp_path / "data", tmp_path / "elsewhere"
    data.mkdir()
    outside.mkdir()
    (data / "eval").symlink_to(outside)
    with pytest.raises(SystemExit):
        grasp_table.main([str(data), "--categories", "mug"])
    assert "leads outside" in capsys.readouterr().err and not any(outside.iterdir())

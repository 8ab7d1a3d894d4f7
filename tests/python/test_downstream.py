"""scripts/downstream.py: contact IoU against brute force, grasps that are antipodal and in
closure, the oracles on a pair of identical shapes, and bad prediction files named."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import godeform
from scripts_under_test import load


ds = load("downstream")


def sphere(n: int, seed: int, stretch=(1.0, 1.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    p = u * np.array(stretch) * 0.4
    normals = u / np.array(stretch)
    return p.astype(np.float32), (normals / np.linalg.norm(normals, axis=1, keepdims=True)).astype(np.float32)


def write_shape(root: Path, sid: str, points: np.ndarray, normals: np.ndarray, labels: np.ndarray, names: list[str]) -> None:
    folder = root / "shapes" / sid.rsplit("_", 1)[0] / sid
    folder.mkdir(parents=True)
    godeform.write_ply(str(folder / "points.ply"), points, normals=normals, properties={"part": labels.astype(np.int32)})
    (folder / "parts.json").write_text(json.dumps(names))


def test_contact_iou_matches_brute_force():
    rng = np.random.default_rng(5)
    for _ in range(5):
        n, m = rng.integers(20, 80, 2)
        deformed, target_points = rng.uniform(-1, 1, (n, 3)), rng.uniform(-1, 1, (m, 3))
        region = rng.random(n) < 0.4
        target = ds.Shape.__new__(ds.Shape)
        target.points, target.parts = target_points, np.where(rng.random(m) < 0.5, "handle", "body")
        nearest = np.argmin(((target_points[:, None] - deformed[None]) ** 2).sum(-1), axis=1)
        moved, truth = region[nearest], target.parts == "handle"
        expected = (moved & truth).sum() / (moved | truth).sum()
        assert ds.contact_iou(deformed, region, target, "handle") == pytest.approx(expected, abs=1e-12)


def test_planned_grasps_are_antipodal_and_in_closure(tmp_path):
    p, n = sphere(300, 1, stretch=(1.0, 0.6, 1.4))
    labels = (p[:, 1] > 0).astype(np.int32)
    write_shape(tmp_path, "mug_0000", p, n, labels, ["body", "handle"])
    shape = ds.Shape(tmp_path / "shapes" / "mug" / "mug_0000")
    grasp = ds.plan_grasp(shape, "handle")
    assert grasp is not None and len(set(grasp.tolist())) == 4
    assert (shape.parts[grasp] == "handle").all()
    for a, b in (grasp[:2], grasp[2:]):
        d = shape.points[b] - shape.points[a]
        d /= np.linalg.norm(d)
        assert min(float(-shape.normals[a] @ d), float(shape.normals[b] @ d)) > 0.8
    assert ds.quality(shape.points[grasp], -shape.normals[grasp], shape.points)["closure"]
    few = shape.parts.copy()
    few[:] = "body"
    few[:3] = "handle"
    shape.parts = few
    assert ds.plan_grasp(shape, "handle") is None


def test_identical_shapes_score_perfectly_and_predictions_are_read_in_template_order(tmp_path, capsys):
    p, n = sphere(256, 2, stretch=(1.0, 0.7, 1.2))
    labels = (p[:, 0] > 0.1).astype(np.int32)
    write_shape(tmp_path, "mug_0000", p, n, labels, ["body", "handle"])
    write_shape(tmp_path, "mug_0001", p, n, labels, ["body", "handle"])
    pairs = tmp_path / "pairs.jsonl"
    pairs.write_text(json.dumps({"method": "identity", "selection": "random", "target": "mug_0001", "template": "mug_0000", "category": "mug", "seen": True}) + "\n")
    # A prediction that is the template itself, stored in a shuffled order.
    predictions = tmp_path / "pred"
    predictions.mkdir()
    order = np.random.default_rng(0).permutation(len(p)).astype(np.uint32)
    godeform.write_ply(str(predictions / "mug_0001__mug_0000.ply"), p[order], properties={"template_index": order})
    out = tmp_path / "rows.jsonl"
    assert ds.main([str(tmp_path), "--pairs", str(pairs), "--method", f"model={predictions}", "--out", str(out)]) == 0
    rows = [json.loads(line) for line in out.read_text().splitlines()]
    assert [r["method"] for r in rows] == ["identity", "oracle-emd", "oracle-part", "model"]
    for r in rows:
        assert r["contact_iou"] == 1.0 and r["on_part"] == 1.0 and r["surface_distance"] < 1e-6 and r["closure"], r
    assert "| model | seen | 1 | 100.0 (+0.0" in capsys.readouterr().out


def test_a_prediction_that_is_not_a_permutation_is_named(tmp_path):
    p, _ = sphere(16, 3)
    path = tmp_path / "bad.ply"
    godeform.write_ply(str(path), p, properties={"template_index": np.zeros(16, np.uint32)})
    with pytest.raises(ValueError, match="bad.ply: template_index is not a permutation"):
        ds.prediction(path, 16)

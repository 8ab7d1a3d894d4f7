"""scripts/paired_differences.py against numpy and scipy on random result rows, with a
stale row (another template for the same target) that must not be paired."""

from __future__ import annotations

import json

import numpy as np
from scipy import stats
from scripts_under_test import load


def test_means_and_standard_errors_match_scipy_on_shared_pairs(tmp_path, capsys):
    rng = np.random.default_rng(3)
    n = 9
    base_cd, model_cd = rng.uniform(1e-3, 9e-3, n), rng.uniform(1e-3, 9e-3, n)
    base_emd, model_emd = rng.uniform(0.02, 0.1, n), rng.uniform(0.02, 0.1, n)
    rows = []
    for i in range(n):
        common = {"selection": "retrieved", "target": f"mug_{i:04d}", "template": f"mug_t{i % 3}", "category": "mug", "seen": False}
        rows.append({**common, "method": "identity", "cd": base_cd[i], "emd": base_emd[i]})
        rows.append({**common, "method": "model@abc", "cd": model_cd[i], "emd": model_emd[i]})
    # A stale identity row of another retrieval (other template): not a pair of the model's.
    rows.append({"method": "identity", "selection": "retrieved", "target": "mug_0000", "template": "mug_t9", "category": "mug", "seen": False, "cd": 1.0, "emd": 1.0})
    path = tmp_path / "r.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert load("paired_differences").main(["identity", str(path), "--selection", "retrieved"]) == 0
    line = next(l for l in capsys.readouterr().out.splitlines() if l.startswith("| model@abc"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[1:3] == ["unseen", str(n)]
    for cell, d in ((cells[3], (model_cd - base_cd) * 1e3), (cells[4], (model_emd - base_emd) * 1e2)):
        mean, se = (float(x) for x in cell.split("±"))
        assert abs(mean - d.mean()) < 0.006 and abs(se - stats.sem(d)) < 0.006, (cell, d.mean(), stats.sem(d))
    assert cells[5] == f"{np.mean(model_cd < base_cd):.0%}"

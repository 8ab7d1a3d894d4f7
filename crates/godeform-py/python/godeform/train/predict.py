"""Predictions of a trained network (PyTorch) on a dataset's test targets, written as
``OUT/<target>__<template>.ply`` for ``godeform eval --method predictions:OUT``.

This is how networks the Rust inference does not run are scored: the ablations of the
paper's Table 2 (trained ones, and ``view_aggregation`` switched off at test time, which
changes no weights). Templates are chosen as ``godeform eval`` chooses them: ``random``
from the manifest, ``retrieved`` from the file ``godeform eval --selection retrieved``
writes (``DATASET/eval/retrieved-canonical.json``).
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import torch

import godeform

from ..model.config import GODeformConfig
from ..model.export import load_weights
from ..model.network import GODeform
from ..model.template import part_rows
from .dataset import Dataset, DatasetError

#: Switches that leave the weights as they are, so a trained network runs with them off.
TEST_TIME_SWITCHES = ("view_aggregation", "multi_view_template", "primary_view_selection", "primary_view_query")


def load_network(weights: str | Path, config: str | Path, switches: dict[str, bool]) -> GODeform:
    """The network of ``weights`` + ``config`` with test-time ``switches`` applied."""
    c = GODeformConfig.from_json(Path(config).read_text())
    for name in switches:
        if name not in TEST_TIME_SWITCHES:
            raise ValueError(f"--switch {name}: only {', '.join(TEST_TIME_SWITCHES)} can change at test time (the others change the weights)")
    c = dataclasses.replace(c, ablation=dataclasses.replace(c.ablation, **switches))
    model = GODeform(c)
    load_weights(model, weights)
    return model.eval()


def pairs(dataset: Dataset, selection: str) -> list[tuple[str, str]]:
    """(target, template) of every test target under ``selection`` (random, or a
    retrieved-templates JSON file)."""
    manifest = json.loads(dataset.manifest_text)
    if selection == "random":
        return [(p["target"], p["template"]) for p in manifest["random_pairs"]]
    path = Path(selection)
    try:
        chosen = json.loads(path.read_text())["templates"]
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: missing (run godeform eval --selection retrieved first)") from None
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise ValueError(f"{path}: not a retrieved-templates file ({e!r})") from None
    return [(t, chosen[t]) for t in dataset.ids("test", seen=None) if t in chosen]


@torch.no_grad()
def predict(model: GODeform, dataset: Dataset, chosen: list[tuple[str, str]], out: str | Path, steps: int = 1, labels: bool = True) -> int:
    """Writes the deformation of each (target, template) into ``out``; files already there
    are kept (a rerun resumes). Returns the number written. ``labels``: give a network with
    a part-label input the templates' labels (False: every point unknown)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    prepared = {}
    written = 0
    for i, (target, template) in enumerate(chosen):
        path = out / f"{target}__{template}.ply"
        if path.exists():
            continue
        if template not in prepared:
            points = torch.from_numpy(dataset.points(template))[None]
            prepared[template] = model.prepare_template(points, dataset.template_views(template))
            if model.config.part_labels and labels:
                rows = part_rows(dataset.part_names(template), model.config.part_labels, points.shape[1])
                prepared[template].parts = rows[None]
        tokens, global_token = model.encode(dataset.encoder_pixels([dataset.view(target, 0)]))
        deformed = model(prepared[template], tokens, global_token, steps=steps)[0].numpy()
        partial = path.with_suffix(".partial")
        godeform.write_ply(str(partial), np.ascontiguousarray(deformed, dtype=np.float32))
        partial.rename(path)
        written += 1
        if written % 25 == 0 or i + 1 == len(chosen):
            print(f"  {i + 1}/{len(chosen)} pairs", file=sys.stderr, flush=True)
    return written

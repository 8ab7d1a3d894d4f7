"""The quality check of a pretraining run on held-out shapes (a dataset of another seed).

On the views of the held-out dataset's seen categories (templates' K views, targets' one):

- dense heads, on the patches at least half covered by the object: the mean Euclidean xyz
  error (canonical units, bounding-box diagonal 1), the mean absolute relative-depth error
  and the mean normal angle, each next to the trivial baseline that predicts the held-out
  set's mean (mean xyz, mean depth, normalised mean normal); the mask IoU;
- global head: category accuracy (chance: the largest class's share) and the viewing
  direction's mean angle error (baseline: the normalised mean direction);
- part head (a run with part classes), on the labelled patches at least half covered:
  how often the most likely class is the patch's largest share, against predicting each
  category's most frequent class (the category given);
- global-token retrieval by cosine, as the deformation network uses it, for each target
  view (held-out ``train`` and ``test`` targets) against the template views:
  - ``category``: how often the most similar template view (over all templates) is of the
    target's category, against chance (the share of template views of that category);
  - ``primary view``: for every template of the target's category, the angle between the
    target's viewing direction and that of the template view picked by cosine; its mean
    against random picks (mean over the K views) and the best possible pick (the minimum),
    and how often the pick is the best view (chance 1/K).

The same retrieval numbers for the untrained encoder (the run's seeded initialisation)
show what the pretraining added beyond raw-pixel similarity.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..model.preprocessing import preprocess
from .data import Views
from .heads import Pretrainer
from .trainer import PretrainConfig, load_checkpoint, model_from_checkpoint

__all__ = ["evaluate", "format_report", "part_accuracy", "retrieval"]


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles in degrees between rows of unit vectors."""
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))


@torch.no_grad()
def _predict(model: Pretrainer, views: Views, c: PretrainConfig, batch_size: int) -> dict[str, np.ndarray]:
    mc = c.model_config()
    outs: dict[str, list] = {}
    for start in range(0, len(views), batch_size):
        pixels = preprocess(views.rgb[start : start + batch_size], mc.encoder, mc.preprocess)
        out = model(pixels)
        out.pop("tokens")
        for k, v in out.items():
            outs.setdefault(k, []).append(v.numpy())
    return {k: np.concatenate(v) for k, v in outs.items()}


def retrieval(global_tokens: np.ndarray, views: Views) -> dict[str, float]:
    """The retrieval numbers (module docstring) of per-view global tokens (V, D)."""
    g = global_tokens / np.linalg.norm(global_tokens, axis=1, keepdims=True)
    roles = np.array([v.role for v in views.info])
    shapes = np.array([v.shape for v in views.info])
    targets = np.flatnonzero(roles != "template")
    templates = np.flatnonzero(roles == "template")
    if len(targets) == 0 or len(templates) == 0:
        raise ValueError(f"{views.root}: retrieval needs template and target views")
    sim = g[targets] @ g[templates].T
    cat_t, cat_s = views.category[targets], views.category[templates]
    nearest = templates[np.argmax(sim, axis=1)]
    same = views.category[nearest] == cat_t
    chance = np.mean([np.mean(cat_s == c) for c in cat_t])
    picked, randoms, best, hits, ks = [], [], [], [], []
    for row, t in enumerate(targets):
        for shape in dict.fromkeys(shapes[templates][cat_s == views.category[t]]):
            cols = np.flatnonzero(shapes[templates] == shape)
            angles = _angle(views.direction[templates[cols]], views.direction[t][None])
            k = int(np.argmax(sim[row, cols]))
            picked.append(angles[k])
            randoms.append(angles.mean())
            best.append(angles.min())
            hits.append(angles[k] == angles.min())
            ks.append(len(cols))
    return {
        "category_top1": float(same.mean()),
        "category_chance": float(chance),
        "primary_view_angle": float(np.mean(picked)),
        "primary_view_random_angle": float(np.mean(randoms)),
        "primary_view_best_angle": float(np.mean(best)),
        "primary_view_hit": float(np.mean(hits)),
        "primary_view_hit_chance": float(np.mean(1.0 / np.array(ks))),
    }


def part_accuracy(logits: np.ndarray, views: Views) -> dict[str, float]:
    """The part head's numbers (module docstring) of part logits (V, P, parts)."""
    sel = (views.coverage >= 0.5) & (views.part_weight > 0)
    truth = np.argmax(views.part, -1)
    category = np.broadcast_to(views.category[:, None], sel.shape)
    baseline = np.zeros(sel.shape, dtype=bool)
    for c in np.unique(category[sel]):
        in_c = sel & (category == c)
        baseline |= in_c & (truth == np.bincount(truth[in_c]).argmax())
    return {
        "patches": int(sel.sum()),
        "part_accuracy": float(np.mean(np.argmax(logits, -1)[sel] == truth[sel])) if sel.any() else float("nan"),
        "part_accuracy_category_majority": float(baseline[sel].mean()) if sel.any() else float("nan"),
    }


def evaluate(run: str | Path, data: str | Path, batch_size: int = 32, untrained: bool = True) -> dict:
    """The quality check (module docstring) of run folder ``run``'s latest checkpoint on the
    held-out dataset ``data``; a dict of numbers (``step``, ``views``, ``dense``,
    ``global``, ``retrieval``, and ``retrieval_untrained`` when ``untrained``)."""
    state = load_checkpoint(run)
    model, c = model_from_checkpoint(state)
    mc = c.model_config()
    grid = mc.encoder.image_size // mc.encoder.patch_size
    views = Views(data, grid, c.categories, ("template", "train", "test"), c.parts)
    p = _predict(model, views, c, batch_size)
    sel = views.coverage >= 0.5
    xyz_t, xyz_p = views.xyz[sel], p["xyz"][sel]
    depth_t, depth_p = views.depth[sel], p["depth"][sel]
    has_n = sel & (views.normal_weight > 0)
    n_t = views.normal[has_n]
    n_p = p["normal"][has_n] / np.maximum(np.linalg.norm(p["normal"][has_n], axis=-1, keepdims=True), 1e-9)
    n_mean = n_t.mean(0) / np.linalg.norm(n_t.mean(0))
    pred_mask, true_mask = p["coverage_logit"] > 0, sel
    dense = {
        "patches": int(sel.sum()),
        "xyz_error": float(np.linalg.norm(xyz_p - xyz_t, axis=-1).mean()),
        "xyz_error_mean_baseline": float(np.linalg.norm(xyz_t.mean(0) - xyz_t, axis=-1).mean()),
        "depth_error": float(np.abs(depth_p - depth_t).mean()),
        "depth_error_mean_baseline": float(np.abs(depth_t.mean() - depth_t).mean()),
        "normal_angle": float(_angle(n_p, n_t).mean()),
        "normal_angle_mean_baseline": float(_angle(n_mean[None], n_t).mean()),
        "mask_iou": float((pred_mask & true_mask).sum() / max((pred_mask | true_mask).sum(), 1)),
    }
    d_p = p["direction"] / np.maximum(np.linalg.norm(p["direction"], axis=-1, keepdims=True), 1e-9)
    d_mean = views.direction.mean(0) / np.linalg.norm(views.direction.mean(0))
    counts = np.bincount(views.category, minlength=len(c.categories))
    glob = {
        "category_accuracy": float(np.mean(np.argmax(p["category_logits"], 1) == views.category)),
        "category_majority": float(counts.max() / counts.sum()),
        "view_angle": float(_angle(d_p, views.direction).mean()),
        "view_angle_mean_baseline": float(_angle(d_mean[None], views.direction).mean()),
    }
    report = {"run": str(run), "data": str(data), "step": int(state["step"]), "steps": c.steps, "views": len(views), "dense": dense, "global": glob, "retrieval": retrieval(p["global"], views)}
    if c.parts:
        report["parts"] = part_accuracy(p["part_logits"], views)
    if untrained:
        torch.manual_seed(c.seed)
        fresh = Pretrainer(mc.encoder, len(c.categories), c.head_hidden, len(c.parts)).eval()
        report["retrieval_untrained"] = retrieval(_predict(fresh, views, c, batch_size)["global"], views)
    return report


def format_report(r: dict) -> str:
    """The report of :func:`evaluate` as readable text."""
    d, g, t = r["dense"], r["global"], r["retrieval"]
    u = r.get("retrieval_untrained")
    lines = [
        f"pretraining check: {r['run']} at step {r['step']}/{r['steps']} on {r['views']} held-out views of {r['data']}",
        f"  dense ({d['patches']} patches >= half covered)      model    mean baseline",
        f"    xyz error (canonical units)           {d['xyz_error']:8.4f}  {d['xyz_error_mean_baseline']:8.4f}",
        f"    depth error (canonical units)         {d['depth_error']:8.4f}  {d['depth_error_mean_baseline']:8.4f}",
        f"    normal angle (degrees)                {d['normal_angle']:8.2f}  {d['normal_angle_mean_baseline']:8.2f}",
        f"    mask IoU                              {d['mask_iou']:8.3f}",
        "  global head                              model    baseline",
        f"    category accuracy                     {g['category_accuracy']:8.3f}  {g['category_majority']:8.3f} (majority)",
        f"    viewing direction error (degrees)     {g['view_angle']:8.2f}  {g['view_angle_mean_baseline']:8.2f} (mean)",
    ]
    if "parts" in r:
        q = r["parts"]
        lines.append(f"  part head ({q['patches']} labelled patches)          model    baseline")
        lines.append(f"    part accuracy                         {q['part_accuracy']:8.3f}  {q['part_accuracy_category_majority']:8.3f} (category's majority)")
    lines.append("  global-token retrieval (cosine)          model" + ("  untrained" if u else "") + "   chance / random / best")

    def row(name: str, key: str, fmt: str, ref: str) -> str:
        value = format(t[key], fmt)
        other = f"  {format(u[key], fmt):>9}" if u else ""
        return f"    {name:<38}{value:>8}{other}   {ref}"

    lines.append(row("nearest template view, same category", "category_top1", ".3f", f"{t['category_chance']:.3f}"))
    lines.append(row("primary view angle (degrees)", "primary_view_angle", ".2f", f"{t['primary_view_random_angle']:.2f} / {t['primary_view_best_angle']:.2f}"))
    lines.append(row("primary view is the best view", "primary_view_hit", ".3f", f"{t['primary_view_hit_chance']:.3f}"))
    return "\n".join(lines)


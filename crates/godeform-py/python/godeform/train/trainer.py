"""The training loop: features from the cache, the objective, Adam with the paper's
schedule, checkpoints, logs, DDP, and the export of the weights.

A run folder holds ``config.json`` (the trainer config), ``model.json`` (the model config
it resolved to), ``log.jsonl`` (one JSON object per logged step), ``curves.png``,
``checkpoint.pt`` (the latest checkpoint) and, once the last step is done,
``model.safetensors`` with ``model.json`` (:func:`godeform.model.save`), the weights the
Rust side loads.

Determinism: the model is initialised under ``torch.manual_seed(seed)``; pairs and flow
times are functions of (seed, step) (:mod:`godeform.train.pairs`); a checkpoint holds the
step, model, optimiser and scheduler states (and the torch / numpy / Python RNG states), so
a run stopped and resumed ends with the same weights as one run straight through (same
seed, same number of processes and threads).

DDP: under ``torchrun`` (``WORLD_SIZE`` > 1) the processes join a process group (gloo on
the CPU, NCCL on CUDA), split each global batch (:class:`~godeform.train.pairs.PairPlan`),
average gradients through ``DistributedDataParallel`` and the logged terms through an
all-reduce; only rank 0 writes checkpoints, logs and exports. A run folder on more than
one machine must be on a shared file system.
"""

from __future__ import annotations

import json
import math
import os
import random
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch.nn.parallel import DistributedDataParallel

import godeform

from ..model import GODeform, save
from ..model.config import GODeformConfig
from ..model.export import load_weights
from ..model.template import part_rows
from .cache import FeatureCache, default_cache_dir
from .config import OptimConfig, TrainConfig, model_config
from .dataset import Dataset, part_vocabulary
from .objective import TERMS, Batch, Objective, correspondence, part_labels, template_graph
from .pairs import PairPlan
from .silhouette import TargetSilhouettes
from .plot import plot_curves

__all__ = ["CheckpointError", "Distributed", "Result", "export_checkpoint", "load_checkpoint", "lr_factor", "train"]

CHECKPOINT_FORMAT = "godeform-train-checkpoint-1"
PART_DROPOUT_STREAM = 7
"""Which templates a step shows unlabelled: numpy's generator on (seed, this, step), so a
resumed run draws what the uninterrupted one does."""
SHORT = {"flow_matching": "fm", "chamfer": "cd", "laplacian": "lap", "arap": "arap", "regularization": "reg", "silhouette": "sil", "correspondence": "corr"}


class CheckpointError(ValueError):
    """A checkpoint that cannot be resumed from: the message names the file."""


@dataclass(frozen=True)
class Distributed:
    """This process's place in a DDP run (rank 0 of 1 without one)."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def main(self) -> bool:
        return self.rank == 0


@dataclass
class Result:
    """What :func:`train` did."""

    step: int
    """Steps done (all of ``optim.steps`` unless stopped)."""
    finished: bool
    model: GODeform
    cache_stats: dict
    samples_per_second: float
    """Training throughput over this call's steps (all processes together)."""


def lr_factor(step: int, o: OptimConfig) -> float:
    """The learning rate of step ``step`` (0-based) over ``o.lr``: 1 before ``start =
    floor(anneal_from * steps)``, then ``m + (1 - m) (1 + cos(pi (step - start) / (steps -
    start))) / 2`` with ``m = min_lr / lr``."""
    start = int(o.anneal_from * o.steps)
    if step < start:
        return 1.0
    m = o.min_lr / o.lr
    progress = (step - start) / max(1, o.steps - start)
    return m + (1 - m) * 0.5 * (1 + math.cos(math.pi * min(progress, 1.0)))


def _init_distributed(device: str) -> Distributed:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Distributed()
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if device.startswith("cuda") else "gloo")
    return Distributed(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))


def _say(d: Distributed, text: str) -> None:
    if d.main:
        print(text, file=sys.stderr, flush=True)


def _atomic_torch_save(obj, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def load_checkpoint(path: str | Path) -> dict:
    """A checkpoint written by :func:`train`, checked for its format."""
    path = Path(path)
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: missing") from None
    except Exception as e:  # torch.load's unpickling and zip errors
        raise CheckpointError(f"{path}: not a readable checkpoint ({e})") from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not a godeform training checkpoint (format {CHECKPOINT_FORMAT})")
    return state


def export_checkpoint(checkpoint: str | Path, out: str | Path) -> tuple[Path, Path]:
    """Writes the weights of ``checkpoint`` as ``out/model.safetensors`` + ``out/model.json``."""
    state = load_checkpoint(checkpoint)
    model = GODeform(GODeformConfig.from_json(state["model_config"]))
    model.load_state_dict(state["model"])
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    save(model, out / "model.safetensors", out / "model.json", trained_steps=state["step"])
    return out / "model.safetensors", out / "model.json"


class _Interrupt:
    """SIGINT / SIGTERM set a flag; the loop checkpoints after the step and stops."""

    def __init__(self):
        self.flag = False
        self._old = {}

    def __enter__(self):
        for s in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[s] = signal.signal(s, self._handle)
            except ValueError:  # not the main thread
                pass
        return self

    def _handle(self, signum, frame):
        self.flag = True

    def __exit__(self, *exc):
        for s, old in self._old.items():
            signal.signal(s, old)


def _read_log(path: Path, upto: int) -> list[str]:
    if not path.exists():
        return []
    keep = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line)["step"] <= upto:
                keep.append(line)
        except (json.JSONDecodeError, KeyError, TypeError):
            continue
    return keep


def train(
    dataset: str | Path,
    run: str | Path,
    config: TrainConfig | None = None,
    resume: bool = False,
    stop_after: int | None = None,
    device: str = "cpu",
) -> Result:
    """Trains on ``dataset`` into the run folder ``run`` (see the module docstring).

    ``resume`` continues from ``run/checkpoint.pt`` with the config stored in it (a
    ``config`` given as well must equal it); without it the folder must hold no
    checkpoint. ``stop_after`` ends the call after that many steps (counted from step 0)
    with a checkpoint, as an interruption would. Only rank 0 writes.
    """
    d = _init_distributed(device)
    run = Path(run)
    checkpoint_path = run / "checkpoint.pt"
    state = None
    if resume:
        state = load_checkpoint(checkpoint_path)
        stored = TrainConfig.from_json(state["train_config"], f"{checkpoint_path} (train_config)")
        if config is not None and config != stored:
            raise CheckpointError(f"{checkpoint_path}: the run was started with another config; resume without one, or start a new run folder")
        if state["world_size"] != d.world:
            _say(d, f"warning: {checkpoint_path} was written by {state['world_size']} processes, resuming with {d.world}: the batches stay the same, the rounding may not")
        config = stored
        mconfig = GODeformConfig.from_json(state["model_config"])
    else:
        if checkpoint_path.exists():
            raise CheckpointError(f"{checkpoint_path}: exists; pass --resume to continue that run, or choose a new run folder")
        config = config or TrainConfig()
        mconfig = model_config(config)
        if config.part_labels and not mconfig.part_labels:
            mconfig = mconfig.replace(part_labels=part_vocabulary(Dataset(dataset, mconfig)))
    o = config.optim
    if o.batch_size % d.world:
        raise ValueError(f"optim.batch_size: {o.batch_size} does not split over {d.world} processes")
    if d.main:
        run.mkdir(parents=True, exist_ok=True)
        _atomic_text(run / "config.json", config.to_json())
        _atomic_text(run / "model.json", mconfig.to_json())

    torch.manual_seed(config.seed)
    model = GODeform(mconfig)
    if state is not None:
        model.load_state_dict(state["model"])  # the encoder too: the features' key is that of the run's own encoder
        if str(Path(dataset).resolve()) != state["dataset"]:
            _say(d, f"warning: {checkpoint_path} was trained on {state['dataset']}, resuming on {Path(dataset).resolve()}")
    else:
        if config.init_weights:
            load_weights(model, config.init_weights, may_miss=("part_embed.weight",))
        if config.encoder_weights:
            load_weights(model.encoder, config.encoder_weights)
        elif not config.init_weights:
            _say(d, "warning: no encoder_weights: the image encoder is a random initialisation (fine for tests, useless for a model)")
    model.to(device)

    data = Dataset(dataset, mconfig)
    plan = PairPlan(data, config.seed, o.batch_size, config.nearest_pairs)
    cache = FeatureCache(config.cache_dir or default_cache_dir(), model, data, config.white_background)
    _say(d, f"features: {cache.folder}")
    started = time.monotonic()

    def progress(n, total):
        if d.main and (n == total or n % 50 == 0):
            print(f"  encoded or checked {n}/{total} shapes", file=sys.stderr, flush=True)

    cache.fill(plan.template_ids(), plan.targets, d.rank, d.world, progress)
    if d.world > 1:
        dist.barrier()
    _say(d, f"features ready in {time.monotonic() - started:.1f} s ({cache.stats})")

    objective = Objective(model, config)
    parameters = [p for p in model.parameters() if p.requires_grad]
    embed = [model.part_embed.weight] if mconfig.part_labels and config.part_lr > 0 else []
    groups = [{"params": [p for p in parameters if all(p is not e for e in embed)]}]
    if embed:
        groups.append({"params": embed, "lr": config.part_lr})
    optimizer = torch.optim.Adam(groups, lr=o.lr, betas=tuple(o.betas), eps=o.eps, weight_decay=o.weight_decay)
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, lambda s: lr_factor(s, o))
    step = 0
    if state is not None:
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["rng"]["torch"])
        np.random.set_state(state["rng"]["numpy"])
        random.setstate(state["rng"]["python"])
        step = state["step"]
        _say(d, f"resumed {checkpoint_path} at step {step}")
    wrapped = DistributedDataParallel(objective) if d.world > 1 else objective

    log_path = run / "log.jsonl"
    if d.main:
        _atomic_text(log_path, "".join(line + "\n" for line in _read_log(log_path, step if state is not None else -1)))
    graphs: dict[str, godeform.Graph] = {}
    assignments: dict[tuple[str, str], np.ndarray] = {}
    names: dict[str, np.ndarray | None] = {}

    def part_names(id: str) -> np.ndarray | None:
        if id not in names:
            names[id] = data.part_names(id)
        return names[id]

    silhouettes = TargetSilhouettes(data, config.silhouette.resolution) if config.silhouette.needs_template_masks(config.loss) else None

    def make_batch(pairs, t, step) -> Batch:
        targets, templates = [p[0] for p in pairs], [p[1] for p in pairs]
        template, intrinsics = cache.template(templates)
        if mconfig.part_labels:
            n = template.points.shape[1]
            shown = np.random.default_rng((config.seed, PART_DROPOUT_STREAM, step)).random(len(pairs)) >= config.part_dropout
            template.parts = torch.stack([part_rows(part_names(tpl) if keep else None, mconfig.part_labels, n) for tpl, keep in zip(templates, shown)])
        target = cache.target(targets)
        if silhouettes is not None:
            target["template_masks"] = silhouettes(targets, intrinsics, template.world_from_camera, target["mask"].shape[-1])
        x1, labels = [], []
        for (tgt, tpl), x0, p in zip(pairs, template.points, target["points"]):
            names = (part_names(tpl), part_names(tgt)) if config.part_mismatch > 0 or config.chamfer_part_mismatch > 0 else (None, None)
            parts = None if names[0] is None or names[1] is None else names
            if (tpl, tgt) not in assignments:
                phi = correspondence(x0.numpy(), p.numpy(), parts, config.part_mismatch)
                assignments[(tpl, tgt)] = phi.astype(np.int16 if len(phi) < 2**15 else np.int32)
            x1.append(p[torch.from_numpy(assignments[(tpl, tgt)].astype(np.int64))])
            if config.chamfer_part_mismatch > 0:
                pair = part_labels(parts) if parts is not None else (np.zeros(len(x0), np.uint32), np.zeros(len(p), np.uint32))
                labels.append(torch.from_numpy(np.stack(pair).astype(np.int64)))
            if tpl not in graphs:
                graphs[tpl] = template_graph(x0.numpy(), config)
        move = lambda x: x.to(device)  # noqa: E731
        template = template.to(device)
        parts_tensor = move(torch.stack(labels)) if labels else None
        return Batch(template, move(intrinsics), {k: move(v) for k, v in target.items()}, move(torch.stack(x1)), move(t), [graphs[i] for i in templates], parts_tensor)

    def write_checkpoint() -> None:
        if not d.main:
            return
        _atomic_torch_save(
            {
                "format": CHECKPOINT_FORMAT,
                "step": step,
                "train_config": config.to_json(),
                "model_config": mconfig.to_json(),
                "dataset": str(Path(dataset).resolve()),
                "cache_key": cache.key,
                "world_size": d.world,
                "model": model.state_dict(),
                "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict(),
                "rng": {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()},
            },
            checkpoint_path,
        )
        plot_curves(log_path, run / "curves.png")

    end = o.steps if stop_after is None else min(o.steps, stop_after)
    first_step, loop_started = step, time.monotonic()
    last_checkpoint, last_log, last_log_step = loop_started, loop_started, step
    stopped = False
    with _Interrupt() as interrupt, open(log_path, "a") if d.main else open(os.devnull, "w") as log:
        while step < end:
            epoch, pairs, t = plan.batch(step, d.rank, d.world)
            batch = make_batch(pairs, t, step)
            lr = optimizer.param_groups[0]["lr"]
            loss, terms = wrapped(batch)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if o.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(parameters, o.grad_clip)
            optimizer.step()
            scheduler.step()
            step += 1
            now = time.monotonic()
            values = torch.tensor([loss.item()] + [terms[n].item() if n in terms else float("nan") for n in TERMS], dtype=torch.float64)
            flags = torch.tensor([float(interrupt.flag), float(now - last_checkpoint >= 60 * config.checkpoint_minutes)])
            if d.world > 1:
                dist.all_reduce(values)
                values /= d.world
                dist.all_reduce(flags, op=dist.ReduceOp.MAX)
            if d.main and (step % config.log_every == 0 or step == end):
                rate = (step - last_log_step) * o.batch_size / max(now - last_log, 1e-9)
                last_log, last_log_step = now, step
                record = {"step": step, "epoch": epoch, "lr": lr, "loss": values[0].item()}
                record.update({n: values[i + 1].item() for i, n in enumerate(TERMS) if n in terms})
                record.update({"samples_per_s": rate, "elapsed_s": now - loop_started})
                log.write(json.dumps(record) + "\n")
                log.flush()
                shown = " ".join(f"{SHORT[n]} {record[n]:.4g}" for n in TERMS if n in record)
                print(f"step {step}/{o.steps} (epoch {epoch})  loss {record['loss']:.4g} | {shown} | lr {lr:.3g} | {rate:.1f} samples/s", file=sys.stderr, flush=True)
            if flags[0] > 0:
                stopped = True
                break
            if flags[1] > 0:
                write_checkpoint()
                last_checkpoint = time.monotonic()
        elapsed = time.monotonic() - loop_started
    write_checkpoint()
    finished = step >= o.steps
    if d.main:
        if finished:
            save(model, run / "model.safetensors", run / "model.json", trained_steps=step)
            _say(d, f"done: {run / 'model.safetensors'} and {run / 'model.json'}")
        else:
            why = "interrupted" if stopped else "stopped"
            _say(d, f"{why} at step {step}/{o.steps}: {checkpoint_path}; continue with --resume")
    if d.world > 1:
        dist.barrier()
    rate = (step - first_step) * o.batch_size / max(elapsed, 1e-9)
    return Result(step, finished, model, dict(cache.stats), rate)

"""The pretraining loop: seeded, AdamW with linear warm-up then cosine decay, checkpoints
every few minutes written atomically, an exact resume, and a readable log.

Everything random is a function of the seed and the step: the initialisation comes from
``torch.manual_seed(seed)``; step s takes the views at positions ``[s B, (s + 1) B)`` of the
stream made of one permutation of all views per epoch (epoch e's from
``numpy.random.default_rng([seed, e])``); its colour jitter comes from
``default_rng([seed, s, 1])``, which images of it go on white from ``default_rng([seed, s,
2])``; the learning rate is a function of s. So a run stopped
after any step and resumed from its checkpoint (model, heads and optimizer state) gives
the same weights as an uninterrupted run, bit for bit, with the same number of threads.

A run folder holds ``config.json`` (the run's settings), ``checkpoint.pt`` (the latest),
``log.txt`` (the readable log) and ``log.jsonl`` (the same numbers, one JSON object a
line), and when the last step is done, the export (:mod:`godeform.pretrain.export`).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import time
import typing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..dataset import on_white as put_on_white
from ..model.config import GODeformConfig, tiny
from ..model.preprocessing import preprocess
from .data import SEEN, Views
from .export import export_encoder, load_encoder
from .heads import LOSS_TERMS, Batch, LossWeights, Pretrainer, losses, total_loss

__all__ = ["CheckpointError", "Jitter", "PretrainConfig", "batch_indices", "build", "jitter", "learning_rate", "load_checkpoint", "make_batch", "on_white", "train"]

CHECKPOINT = "checkpoint.pt"
CONFIG = "config.json"


class CheckpointError(ValueError):
    """A run folder or checkpoint that cannot be used as asked: the message names it."""


@dataclass(frozen=True)
class Jitter:
    """Colour jitter per image (0 turns a part off), applied in this order to RGB in [0, 1]:
    brightness ``x b``, contrast ``(x - m) c + m`` (m the image's mean grey), saturation
    ``(x - y) s + y`` (y each pixel's grey), hue: a rotation about the grey axis by ``h``
    turns; ``b, c, s`` uniform in ``[1 - value, 1 + value]``, ``h`` in ``[-hue, hue]``; then
    clipped and rounded back to 8 bits."""

    brightness: float = 0.2
    contrast: float = 0.2
    saturation: float = 0.2
    hue: float = 0.05


@dataclass(frozen=True)
class PretrainConfig:
    """Everything a pretraining run's result depends on (with the dataset's contents and
    the number of threads)."""

    seed: int = 0
    model: str = "tiny"
    """A preset name (``tiny``) or the path of a model config JSON: its encoder and
    preprocessing are used."""
    steps: int = 1000
    batch_size: int = 32
    lr: float = 3e-4
    """Peak learning rate, reached after ``warmup_steps``, then cosine decay to ``min_lr``."""
    min_lr: float = 3e-6
    warmup_steps: int = 50
    weight_decay: float = 0.05
    """AdamW decoupled weight decay, on matrices only (not on biases, norms, layer scales or
    the CLS and register tokens)."""
    betas: tuple[float, ...] = (0.9, 0.999)
    grad_clip: float = 1.0
    """Maximum global gradient norm; 0 disables clipping."""
    head_hidden: int = 256
    tau: float = 0.1
    """Temperature of the global tokens' cosine softmax (``contrast`` term)."""
    tau_target: float = 0.5
    """Temperature of the target similarity softmax (``contrast`` term)."""
    loss: LossWeights = field(default_factory=LossWeights)
    jitter: Jitter = field(default_factory=Jitter)
    white_background: float = 0.0
    """The share of images whose background (outside ``mask.png``) is made white after the
    jitter, as ``godeform deform --mask`` shows a photo's object: so the encoder learns the
    look of a masked photo as well as the render's own background. In [0, 1]."""
    categories: tuple[str, ...] = SEEN
    """The categories whose views are trained on, in the order of the category head's classes."""
    parts: tuple[str, ...] = ()
    """The part head's classes, ``"category/name"`` (:func:`godeform.pretrain.data.dataset_parts`);
    empty: no part head."""
    init: str = ""
    """Encoder weights to start from (an ``encoder.safetensors``, an export folder or an HF
    folder: :func:`godeform.pretrain.load_encoder`) instead of the seeded initialisation;
    the heads start seeded either way."""
    roles: tuple[str, ...] = ("template", "train")
    """Shapes whose views are used: all K views of templates, the one of targets (test
    targets are left out so the same dataset can hold the deformation's test set)."""

    def __post_init__(self):
        if not 0.0 <= self.white_background <= 1.0:
            raise ValueError(f"white_background must be a share in [0, 1], got {self.white_background}")

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), indent=2) + "\n"

    @classmethod
    def from_dict(cls, data: dict) -> PretrainConfig:
        """Strict: unknown fields are a ``ValueError`` naming them."""
        return _build(cls, data, "")

    def model_config(self) -> GODeformConfig:
        if self.model == "tiny":
            return tiny()
        return GODeformConfig.from_json(Path(self.model).read_text())


def _build(cls, data: dict, path: str):
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(data) - names
    if unknown:
        raise ValueError(f"unknown field '{path}{sorted(unknown)[0]}'")
    values = {}
    for k, v in data.items():
        kind = hints[k]
        if dataclasses.is_dataclass(kind):
            v = _build(kind, v, f"{path}{k}.")
        elif typing.get_origin(kind) is tuple:
            v = tuple(v)
        values[k] = v
    return cls(**values)


def learning_rate(c: PretrainConfig, step: int) -> float:
    """The learning rate of step ``step`` (0-based): linear warm-up from ``lr / warmup`` to
    ``lr`` over ``warmup_steps``, then ``min_lr + (lr - min_lr) (1 + cos(pi u)) / 2`` with u
    going from 0 to 1 over the remaining steps."""
    if step < c.warmup_steps:
        return c.lr * (step + 1) / c.warmup_steps
    u = (step - c.warmup_steps) / max(1, c.steps - c.warmup_steps)
    return c.min_lr + (c.lr - c.min_lr) * 0.5 * (1.0 + math.cos(math.pi * min(u, 1.0)))


def batch_indices(seed: int, step: int, batch_size: int, n: int) -> np.ndarray:
    """The views of step ``step`` (module docstring): positions ``[step B, (step + 1) B)`` of
    the concatenated per-epoch permutations of ``range(n)``."""
    positions = np.arange(step * batch_size, (step + 1) * batch_size)
    out = np.empty(batch_size, dtype=np.int64)
    for e in np.unique(positions // n):
        sel = positions // n == e
        out[sel] = np.random.default_rng([seed, int(e)]).permutation(n)[positions[sel] % n]
    return out


def jitter(rgb: np.ndarray, j: Jitter, rng: np.random.Generator) -> np.ndarray:
    """The colour jitter of :class:`Jitter` on uint8 images (B, H, W, 3), drawing 4 numbers
    per image from ``rng`` (always, so the stream does not depend on which parts are on)."""
    draws = rng.uniform(-1.0, 1.0, size=(rgb.shape[0], 4))
    x = rgb.astype(np.float32) / 255.0
    grey_w = np.array([0.299, 0.587, 0.114], dtype=np.float32)
    out = np.empty_like(x)
    for i, (db, dc, ds, dh) in enumerate(draws):
        y = x[i] * np.float32(1.0 + j.brightness * db)
        grey = y @ grey_w
        y = (y - grey.mean()) * np.float32(1.0 + j.contrast * dc) + grey.mean()
        grey = (y @ grey_w)[..., None]
        y = (y - grey) * np.float32(1.0 + j.saturation * ds) + grey
        angle = 2.0 * math.pi * j.hue * dh
        k = np.full(3, 1.0 / math.sqrt(3.0))
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        rot = np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * kx @ kx  # Rodrigues
        out[i] = y @ rot.T.astype(np.float32)
    return np.round(np.clip(out, 0.0, 1.0) * 255.0).astype(np.uint8)


def on_white(rgb: np.ndarray, mask: np.ndarray, share: float, rng: np.random.Generator) -> np.ndarray:
    """uint8 images (B, H, W, 3) with, for each image that a draw from ``rng`` below
    ``share`` picks, every pixel outside its ``mask`` (B, H, W) bool set to 255; one draw
    per image, always."""
    picked = rng.uniform(size=rgb.shape[0]) < share
    out = rgb.copy()
    out[picked] = put_on_white(rgb[picked], mask[picked])
    return out


def make_batch(views: Views, idx: np.ndarray, model_config: GODeformConfig, shape_ids: np.ndarray, rgb: np.ndarray | None = None) -> Batch:
    """The :class:`Batch` of views ``idx`` (``rgb``: their possibly jittered images)."""
    rgb = views.rgb[idx] if rgb is None else rgb
    t = lambda a: torch.from_numpy(np.ascontiguousarray(a[idx]))  # noqa: E731
    return Batch(
        pixels=preprocess(rgb, model_config.encoder, model_config.preprocess),
        xyz=t(views.xyz),
        depth=t(views.depth),
        normal=t(views.normal),
        coverage=t(views.coverage),
        normal_weight=t(views.normal_weight),
        category=t(views.category),
        direction=t(views.direction),
        extent=t(views.extent),
        shape=t(shape_ids),
        part=t(views.part) if views.parts else None,
        part_weight=t(views.part_weight) if views.parts else None,
    )


def shape_index(views: Views) -> np.ndarray:
    """(V,) int64: the index of each view's shape among the distinct shapes."""
    ids = {s: i for i, s in enumerate(dict.fromkeys(v.shape for v in views.info))}
    return np.array([ids[v.shape] for v in views.info], dtype=np.int64)


def build(c: PretrainConfig) -> tuple[Pretrainer, torch.optim.Optimizer]:
    """The seeded network (HF initialisation of the encoder, or the weights of ``c.init``) and
    its AdamW."""
    torch.manual_seed(c.seed)
    model = Pretrainer(c.model_config().encoder, len(c.categories), c.head_hidden, len(c.parts))
    if c.init:
        load_encoder(model, c.init)
    no_decay = ("cls_token", "register_tokens", "mask_token")
    decay, rest = [], []
    for name, p in model.named_parameters():
        (decay if p.ndim >= 2 and not name.endswith(no_decay) else rest).append(p)
    groups = [{"params": decay, "weight_decay": c.weight_decay}, {"params": rest, "weight_decay": 0.0}]
    optimizer = torch.optim.AdamW(groups, lr=c.lr, betas=tuple(c.betas))
    return model, optimizer


def _atomic_save(obj, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def load_checkpoint(run: str | Path) -> dict:
    """The latest checkpoint of run folder ``run``: ``step``, ``model`` (state_dict of
    :class:`Pretrainer`), ``optimizer``, ``config`` (:class:`PretrainConfig` as a dict),
    ``data``, ``threads``, ``seconds``."""
    path = Path(run) / CHECKPOINT
    if not path.exists():
        raise CheckpointError(f"{path}: missing (no step was checkpointed in this run folder yet)")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # a truncated or foreign file
        raise CheckpointError(f"{path}: not a readable checkpoint ({e})") from None


def model_from_checkpoint(state: dict) -> tuple[Pretrainer, PretrainConfig]:
    c = PretrainConfig.from_dict(state["config"])
    model = Pretrainer(c.model_config().encoder, len(c.categories), c.head_hidden, len(c.parts))
    model.load_state_dict(state["model"])
    return model.eval(), c


class _Log:
    def __init__(self, run: Path, quiet: bool):
        self.text = open(run / "log.txt", "a", buffering=1)
        self.json = open(run / "log.jsonl", "a", buffering=1)
        self.quiet = quiet

    def say(self, line: str) -> None:
        stamp = time.strftime("%Y-%m-%d %H:%M:%S")
        self.text.write(f"{stamp}  {line}\n")
        if not self.quiet:
            print(line, flush=True)

    def record(self, data: dict) -> None:
        self.json.write(json.dumps(data) + "\n")

    def close(self) -> None:
        self.text.close()
        self.json.close()


def _duration(seconds: float) -> str:
    seconds = int(seconds)
    return f"{seconds // 3600}h{seconds // 60 % 60:02d}m" if seconds >= 3600 else f"{seconds // 60}m{seconds % 60:02d}s"


def train(
    config: PretrainConfig | None,
    data: str | Path,
    run: str | Path,
    *,
    resume: bool = False,
    stop_after: int | None = None,
    max_minutes: float | None = None,
    threads: int | None = None,
    checkpoint_minutes: float = 5.0,
    log_every: int = 10,
    quiet: bool = False,
) -> dict:
    """Pretrains on the views of ``data`` into run folder ``run``; returns ``{"step",
    "done", "loss"}`` (loss: the mean weighted loss of the last logged interval).

    ``resume``: continue the run in ``run`` from its checkpoint, with its stored config
    (``config`` must be None or equal to it). Without ``resume`` the folder must not hold a
    checkpoint. ``stop_after`` (steps of this call) and ``max_minutes`` stop early after a
    checkpoint, as does SIGTERM or SIGINT (after the step in progress); a later call with
    ``resume`` continues exactly. Checkpoints are written every ``checkpoint_minutes`` and
    at the end; ``threads`` sets torch's thread count (the same count gives the same bits;
    a resume takes the run's count unless given).
    """
    run = Path(run)
    state = load_checkpoint(run) if resume else None
    if state is not None and not threads:
        threads = int(state["threads"])  # the run's own count: the same bits
    if threads:
        torch.set_num_threads(threads)
    threads = torch.get_num_threads()
    if resume:
        stored = PretrainConfig.from_dict(state["config"])
        if config is not None and config != stored:
            raise CheckpointError(f"{run / CHECKPOINT}: the run's config differs from the one given; resume with the stored one (config.json)")
        config = stored
        if Path(state["data"]) != Path(data).resolve():
            raise CheckpointError(f"{run / CHECKPOINT}: the run trains on {state['data']}, not {Path(data).resolve()}")
    else:
        config = config or PretrainConfig()
        if (run / CHECKPOINT).exists():
            raise CheckpointError(f"{run / CHECKPOINT}: the folder already holds a run (pass resume, or use a new folder)")
    c = config
    model_config = c.model_config()
    grid = model_config.encoder.image_size // model_config.encoder.patch_size
    run.mkdir(parents=True, exist_ok=True)
    log = _Log(run, quiet)
    try:
        views = Views(data, grid, c.categories, c.roles, c.parts)
        shapes = shape_index(views)
        model, optimizer = build(c)
        step, seconds = 0, 0.0
        if state is not None:
            model.load_state_dict(state["model"])
            optimizer.load_state_dict(state["optimizer"])
            step, seconds = int(state["step"]), float(state["seconds"])
            if state["threads"] != threads:
                log.say(f"warning: the run used {state['threads']} threads, this process {threads}: the result will not be bit-identical to an uninterrupted run")
            log.say(f"resumed at step {step}/{c.steps} from {run / CHECKPOINT}")
        else:
            (run / CONFIG).write_text(json.dumps({"data": str(Path(data).resolve()), "threads": threads, "pretrain": dataclasses.asdict(c)}, indent=2) + "\n")
            n_params = sum(p.numel() for p in model.encoder.parameters())
            log.say(
                f"pretraining a {n_params / 1e6:.2f} M-parameter encoder on {len(views)} views of {len(set(shapes))} shapes "
                f"({', '.join(c.categories)}; {len(c.parts)} part classes) from {Path(data).resolve()}: {c.steps} steps of {c.batch_size}, seed {c.seed}, {threads} threads"
            )

        def checkpoint() -> None:
            _atomic_save(
                {"step": step, "model": model.state_dict(), "optimizer": optimizer.state_dict(), "config": dataclasses.asdict(c),
                 "data": str(Path(data).resolve()), "threads": threads, "seconds": seconds},
                run / CHECKPOINT,
            )

        stop = {"signal": None}

        def on_signal(signum, _frame):
            stop["signal"] = signum

        handlers = {}
        if threading_is_main():
            for s in (signal.SIGTERM, signal.SIGINT):
                handlers[s] = signal.signal(s, on_signal)
        try:
            model.train()
            started = time.monotonic()
            last_checkpoint = started
            first_step = step
            sums = {k: 0.0 for k in ("loss", *LOSS_TERMS)}
            count, interval_start, last_loss = 0, time.monotonic(), float("nan")
            while step < c.steps:
                idx = batch_indices(c.seed, step, c.batch_size, len(views))
                rgb = jitter(views.rgb[idx], c.jitter, np.random.default_rng([c.seed, step, 1]))
                rgb = on_white(rgb, views.mask[idx], c.white_background, np.random.default_rng([c.seed, step, 2]))
                batch = make_batch(views, idx, model_config, shapes, rgb)
                lr = learning_rate(c, step)
                for g in optimizer.param_groups:
                    g["lr"] = lr
                terms = losses(model(batch.pixels), batch, c.tau, c.tau_target)
                loss = total_loss(terms, c.loss)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), c.grad_clip if c.grad_clip > 0 else float("inf"))
                optimizer.step()
                step += 1
                sums["loss"] += loss.item()
                for k in LOSS_TERMS:
                    sums[k] += terms[k].item()
                count += 1
                now = time.monotonic()
                if count == log_every or step == c.steps:
                    mean = {k: v / count for k, v in sums.items()}
                    last_loss = mean["loss"]
                    rate = count * c.batch_size / max(now - interval_start, 1e-9)
                    eta = (c.steps - step) * c.batch_size / rate
                    terms_text = "  ".join(f"{k} {mean[k]:.4f}" for k in LOSS_TERMS)
                    log.say(f"step {step}/{c.steps}  lr {lr:.2e}  loss {mean['loss']:.4f} | {terms_text} | |g| {float(grad_norm):.2f}  {rate:.1f} img/s  eta {_duration(eta)}")
                    log.record({"step": step, "lr": lr, "grad_norm": float(grad_norm), "images_per_s": rate, **mean})
                    sums = dict.fromkeys(sums, 0.0)
                    count, interval_start = 0, now
                seconds_now = seconds + (now - started)
                out_of_time = max_minutes is not None and now - started >= 60.0 * max_minutes
                asked = stop["signal"] is not None or (stop_after is not None and step - first_step >= stop_after)
                if step == c.steps or out_of_time or asked or now - last_checkpoint >= 60.0 * checkpoint_minutes:
                    seconds, started = seconds_now, now
                    checkpoint()
                    last_checkpoint = now
                    if step < c.steps and (out_of_time or asked):
                        why = f"signal {stop['signal']}" if stop["signal"] is not None else "as asked"
                        log.say(f"stopped ({why}) at step {step}/{c.steps}, checkpointed; continue with --resume")
                        return {"step": step, "done": False, "loss": last_loss}
        finally:
            for s, h in handlers.items():
                signal.signal(s, h)
        if state is not None and int(state["step"]) >= c.steps:
            log.say(f"the run was already complete ({c.steps} steps)")
        export_encoder(model.encoder, run / "export", {"godeform.pretrained_steps": str(step), "godeform.pretrain_seed": str(c.seed)})
        log.say(f"done: {step} steps in {_duration(seconds)}; encoder exported to {run / 'export'}")
        return {"step": step, "done": True, "loss": last_loss}
    finally:
        log.close()


def threading_is_main() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()

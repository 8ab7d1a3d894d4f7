"""Fine-tune the small salient-object network (U-2-Net's `u2netp.onnx`) on a dataset's
renders and their stored masks, and write the result as an ONNX file of the same graph.

    python scripts/salient_finetune.py DATASET RUN_DIR [--steps 3000] [--batch 8] [--keep PHOTOS_DIR]
    python scripts/salient_finetune.py --export RUN_DIR OUT.onnx

The ONNX graph is run in PyTorch by a small interpreter of its own operators (the ones
godeform's Rust interpreter runs, `godeform_model::salient`), so the trained weights go
back into the same graph node for node: the file stays what `--mask-model` and
onnxruntime read. Only the training shapes' views (`role: train`) are used, so a
dataset's test targets and unseen categories stay unseen. The images go through rembg's
preprocessing (Lanczos to 320 x 320, divided by their largest value, ImageNet's mean and
deviation); the loss is U-2-Net's own, the binary cross-entropy of all seven side
outputs against the stored mask. Random horizontal flips.

Trained on renders alone the network forgets photos (its masks of photos drift from the
original network's within a hundred steps). `--keep DIR` holds it to them, as "learning
without forgetting" does (Li and Hoiem 2016): each step adds `--keep-batch` random crops
of the photos in DIR, whose targets are the original network's own seven outputs, with
the same loss weighted by `--keep-weight` (less the targets' own entropy: `drift` in the
log, the KL divergence from the original network). The photos a run is judged on must
not be in DIR. The weights are U-2-Net's with its batch normalisation folded into the
convolutions, some of them of 1e-3 or less: Adam at 1e-4 makes the outputs diverge
within 25 steps, hence the default 1e-5. The run checkpoints every
`--every` steps into RUN_DIR (`state.pt`, with the optimiser and the data order) and
resumes from it; `log.jsonl` has one line per checkpoint.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import onnx
import torch
import torch.nn.functional as F
from onnx import numpy_helper
from PIL import Image

SIDE = 320
MEAN = np.array([0.485, 0.456, 0.406], np.float32)
STD = np.array([0.229, 0.224, 0.225], np.float32)


class OnnxNet(torch.nn.Module):
    """The ONNX graph as a PyTorch module: the convolutions' weights and biases are its
    parameters (named by their initialisers), every other value is computed node by
    node as the file says."""

    def __init__(self, model: onnx.ModelProto):
        super().__init__()
        self.graph = model.graph
        self.params = torch.nn.ParameterDict()
        self.names = {}
        conv_inputs = {i for n in self.graph.node if n.op_type == "Conv" for i in n.input[1:]}
        self.constants = {}
        for t in self.graph.initializer:
            value = torch.from_numpy(numpy_helper.to_array(t).copy())
            if t.name in conv_inputs:
                key = f"p{len(self.names)}"
                self.names[t.name] = key
                self.params[key] = torch.nn.Parameter(value.float())
            else:
                self.constants[t.name] = value
        for n in self.graph.node:
            if n.op_type == "Constant":
                self.constants[n.output[0]] = torch.from_numpy(numpy_helper.to_array(n.attribute[0].t).copy())
        self.input = self.graph.input[0].name
        self.outputs = [o.name for o in self.graph.output]

    def value(self, env, name):
        if name in self.names:
            return self.params[self.names[name]]
        if name in env:
            return env[name]
        return self.constants[name]

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        env = {self.input: x}
        for n in self.graph.node:
            if n.op_type == "Constant":
                continue
            a = {at.name: onnx.helper.get_attribute_value(at) for at in n.attribute}
            ins = [self.value(env, i) if i else None for i in n.input]
            op = n.op_type
            if op == "Conv":
                dil = a.get("dilations", [1, 1])
                out = F.conv2d(ins[0], ins[1], ins[2], padding=a["pads"][:2], dilation=dil)
            elif op == "Relu":
                out = F.relu(ins[0])
            elif op == "Sigmoid":
                out = torch.sigmoid(ins[0])
            elif op == "MaxPool":
                out = F.max_pool2d(ins[0], 2, 2, ceil_mode=bool(a.get("ceil_mode", 0)))
            elif op == "Resize":
                size = [int(v) for v in ins[3][2:]]
                out = F.interpolate(ins[0], size=size, mode="bilinear", align_corners=False)
            elif op == "Concat":
                out = torch.cat(ins, dim=a["axis"])
            elif op == "Add":
                out = ins[0] + ins[1]
            elif op == "Shape":
                out = torch.tensor(ins[0].shape, dtype=torch.int64)
            elif op == "Gather":
                out = ins[0][ins[1]]
            elif op == "Unsqueeze":
                out = ins[0].reshape(1) if ins[0].dim() == 0 else ins[0].unsqueeze(a["axes"][0])
            elif op == "Slice":
                out = ins[0][int(ins[1][0]) : int(ins[2][0])]
            elif op == "Cast":
                out = ins[0].to(torch.int64)
            else:
                raise ValueError(f"node {n.name} ({op}) is not supported")
            env[n.output[0]] = out
        return [env[o] for o in self.outputs]

    def to_onnx(self, model: onnx.ModelProto) -> onnx.ModelProto:
        """A copy of `model` with this module's weights in its initialisers."""
        out = onnx.ModelProto()
        out.CopyFrom(model)
        for t in out.graph.initializer:
            if t.name in self.names:
                array = self.params[self.names[t.name]].detach().numpy().astype(np.float32)
                t.CopyFrom(numpy_helper.from_array(array, t.name))
        return out


def preprocess(rgb: Image.Image) -> np.ndarray:
    """rembg's input: Lanczos to SIDE x SIDE, over the largest value, ImageNet-normalised;
    `[3, SIDE, SIDE]` float32."""
    a = np.asarray(rgb.convert("RGB").resize((SIDE, SIDE), Image.LANCZOS), np.float32)
    a = a / max(float(a.max()), 1e-6)
    return ((a - MEAN) / STD).transpose(2, 0, 1)


def training_views(dataset: Path) -> list[Path]:
    """The view folders (rgb.png, mask.png) of the dataset's training shapes; a view whose
    files lead outside the dataset (a link, or `..` in the manifest) is refused."""
    manifest = json.loads((dataset / "manifest.json").read_text())
    root = dataset.resolve()
    views = []
    for e in manifest["shapes"]:
        if e["role"] != "train":
            continue
        folder = dataset / "shapes" / e["category"] / e["id"] / "views"
        for view in sorted(p for p in folder.iterdir() if (p / "mask.png").exists()):
            for f in (view / "rgb.png", view / "mask.png"):
                if not f.resolve().is_relative_to(root):
                    sys.exit(f"{f}: leads outside the dataset {dataset} (to {f.resolve()}); refusing it")
            views.append(view)
    if not views:
        sys.exit(f"{dataset}: no training views with a mask.png")
    return views


def batch(views: list[Path], rng: np.random.Generator, size: int):
    xs, ys = [], []
    for i in rng.integers(0, len(views), size):
        rgb = Image.open(views[i] / "rgb.png")
        mask = Image.open(views[i] / "mask.png").convert("L").resize((SIDE, SIDE), Image.BILINEAR)
        x, y = preprocess(rgb), np.asarray(mask, np.float32) / 255.0
        if rng.random() < 0.5:
            x, y = x[:, :, ::-1], y[:, ::-1]
        xs.append(x.copy())
        ys.append(y.copy())
    return torch.from_numpy(np.stack(xs)), torch.from_numpy(np.stack(ys))[:, None]


def photos(folder: Path) -> list[Image.Image]:
    """The RGB images of `folder` (.jpg, .png), at least 64 pixels a side."""
    images = [Image.open(p).convert("RGB") for p in sorted(folder.iterdir()) if p.suffix.lower() in (".jpg", ".png")]
    images = [im for im in images if min(im.size) >= 64]
    if not images:
        sys.exit(f"{folder}: no photos (.jpg, .png, at least 64 pixels a side)")
    return images


def crops(images: list[Image.Image], rng: np.random.Generator, size: int) -> torch.Tensor:
    """`size` random crops (a quarter to all of a photo's area, any aspect up to 2:1),
    flipped at random, preprocessed."""
    xs = []
    for i in rng.integers(0, len(images), size):
        im = images[i]
        w, h = im.size
        area = rng.uniform(0.25, 1.0) * w * h
        aspect = np.exp(rng.uniform(-np.log(2), np.log(2)))
        cw, ch = min(w, int(np.sqrt(area * aspect))), min(h, int(np.sqrt(area / aspect)))
        x0, y0 = int(rng.integers(0, w - cw + 1)), int(rng.integers(0, h - ch + 1))
        x = preprocess(im.crop((x0, y0, x0 + cw, y0 + ch)))
        xs.append((x[:, :, ::-1] if rng.random() < 0.5 else x).copy())
    return torch.from_numpy(np.stack(xs))


def side_loss(outs: list[torch.Tensor], targets) -> torch.Tensor:
    """U-2-Net's loss: the binary cross-entropy of every side output against its target
    (one mask for all, or one per output)."""
    targets = targets if isinstance(targets, list) else [targets] * len(outs)
    return sum(F.binary_cross_entropy(o.clamp(1e-6, 1 - 1e-6), t) for o, t in zip(outs, targets))


def train(args) -> None:
    model = onnx.load(str(args.weights))
    net = OnnxNet(model)
    teacher = OnnxNet(model).requires_grad_(False)
    keep = photos(args.keep) if args.keep else []
    opt = torch.optim.Adam(net.parameters(), lr=args.lr)
    args.run.mkdir(parents=True, exist_ok=True)
    state_path = args.run / "state.pt"
    step, rng = 0, np.random.default_rng(args.seed)
    if state_path.exists():
        state = torch.load(state_path, weights_only=False)
        net.load_state_dict(state["net"])
        opt.load_state_dict(state["opt"])
        step, rng = state["step"], state["rng"]
        print(f"resumed at step {step}", file=sys.stderr)
    views = training_views(args.dataset)
    print(f"{len(views)} training views", file=sys.stderr)
    (args.run / "config.json").write_text(json.dumps({k: str(v) for k, v in vars(args).items()}, indent=1))
    losses, began = [], time.perf_counter()
    while step < args.steps:
        x, y = batch(views, rng, args.batch)
        loss = side_loss(net(x), y)
        drift = torch.zeros(())
        if keep:
            k = crops(keep, rng, args.keep_batch)
            with torch.no_grad():
                targets = teacher(k)
            # The cross-entropy less the targets' own entropy: the KL divergence from the
            # original network's outputs, 0 while the network is unchanged.
            drift = side_loss(net(k), targets) - side_loss(targets, targets).detach()
        opt.zero_grad()
        (loss + args.keep_weight * drift).backward()
        opt.step()
        step += 1
        losses.append((float(loss.detach()), float(drift.detach())))
        if step % args.every == 0 or step == args.steps:
            torch.save({"net": net.state_dict(), "opt": opt.state_dict(), "step": step, "rng": rng}, state_path.with_suffix(".tmp"))
            state_path.with_suffix(".tmp").replace(state_path)
            loss_mean, drift_mean = np.mean(losses, axis=0)
            line = {"step": step, "loss": float(loss_mean), "drift": float(drift_mean),
                    "s_per_step": (time.perf_counter() - began) / len(losses)}
            with open(args.run / "log.jsonl", "a") as f:
                f.write(json.dumps(line) + "\n")
            print(line, file=sys.stderr, flush=True)
            losses, began = [], time.perf_counter()


def export(run: Path, out: Path, weights: Path) -> None:
    model = onnx.load(str(weights))
    net = OnnxNet(model)
    net.load_state_dict(torch.load(run / "state.pt", weights_only=False)["net"])
    onnx.save(net.to_onnx(model), str(out))
    print(f"wrote {out}", file=sys.stderr)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("dataset", type=Path, nargs="?")
    parser.add_argument("run", type=Path, nargs="?")
    parser.add_argument("--export", nargs=2, type=Path, metavar=("RUN_DIR", "OUT"))
    parser.add_argument("--weights", type=Path, default=Path("assets/salient/u2netp.onnx"))
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--lr", type=float, default=1e-5)
    parser.add_argument("--keep", type=Path, default=None)
    parser.add_argument("--keep-batch", type=int, default=1)
    parser.add_argument("--keep-weight", type=float, default=1.0)
    parser.add_argument("--every", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(2)
    if args.export:
        export(*args.export, args.weights)
    elif args.dataset and args.run:
        train(args)
    else:
        parser.error("give DATASET RUN_DIR, or --export RUN_DIR OUT")


if __name__ == "__main__":
    main()

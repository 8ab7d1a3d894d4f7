"""``python -m godeform.train``: train, print the default config, export a checkpoint.

    python -m godeform.train run DATASET RUN [--config train.json] [--set optim.lr=3e-4 ...]
                                             [--resume] [--stop-after N] [--device cpu]
                                             [--threads N]
    python -m godeform.train config            # the default trainer config as JSON
    python -m godeform.train export CHECKPOINT OUT
    python -m godeform.train average MODEL_A MODEL_B OUT [--weight 0.5]
    python -m godeform.train predict MODEL_DIR DATASET OUT [--selection random|RETRIEVED.json]
                                             [--switch view_aggregation=false] [--steps 1]

Under ``torchrun --nproc_per_node P -m godeform.train run ...`` the run uses DDP. Exit
codes: 0 done (or stopped as asked), 2 an error (the message names the file or field).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
from safetensors import SafetensorError

from .config import TrainConfig
from .dataset import Dataset, DatasetError
from ..model.export import WeightsError, average
from .predict import load_network, pairs, predict
from .trainer import CheckpointError, export_checkpoint, train


def _config(args) -> TrainConfig | None:
    if args.config is None and not args.set:
        return None
    data = {}
    source = "config"
    if args.config is not None:
        source = args.config
        try:
            data = json.loads(Path(args.config).read_text())
        except FileNotFoundError:
            raise FileNotFoundError(f"{args.config}: missing") from None
        except json.JSONDecodeError as e:
            raise ValueError(f"{args.config}: not valid JSON: {e}") from None
    for item in args.set:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--set {item!r}: expected FIELD=VALUE, e.g. optim.lr=3e-4")
        try:
            value = json.loads(text)
        except json.JSONDecodeError:
            value = text
        node = data
        *parents, last = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise ValueError(f"--set {item!r}: {p} is not an object")
        node[last] = value
    return TrainConfig.from_json(json.dumps(data), source)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m godeform.train", description="Train the GODeform network on a godeform dataset.")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="train (or resume) into a run folder")
    run.add_argument("dataset", help="dataset folder (manifest.json, shapes/)")
    run.add_argument("run", help="run folder: config, log, curves, checkpoint, exported weights")
    run.add_argument("--config", help="trainer config JSON (fields left out take the defaults)")
    run.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE", help="override one config field (JSON value), e.g. --set optim.steps=1000")
    run.add_argument("--resume", action="store_true", help="continue from RUN/checkpoint.pt with its stored config")
    run.add_argument("--stop-after", type=int, metavar="N", help="stop (with a checkpoint) after step N")
    run.add_argument("--device", default="cpu", help="torch device (default cpu)")
    run.add_argument("--threads", type=int, metavar="N", help="torch CPU threads (default: torch's choice; results are bitwise reproducible for a fixed N)")
    sub.add_parser("config", help="print the default trainer config")
    export = sub.add_parser("export", help="write a checkpoint's weights as model.safetensors + model.json")
    export.add_argument("checkpoint")
    export.add_argument("out")
    avg = sub.add_parser("average", help="write the weight average (1 - w) A + w B of two networks of one config (a fine-tune and its start: WiSE-FT)")
    avg.add_argument("a", help="folder with model.safetensors and model.json")
    avg.add_argument("b", help="folder with model.safetensors and model.json (the same config as A)")
    avg.add_argument("out", help="folder to write model.safetensors + model.json")
    avg.add_argument("--weight", type=float, default=0.5, help="B's share w in [0, 1] (default 0.5)")
    pred = sub.add_parser("predict", help="write a network's deformations of a dataset's test targets as PLY files")
    pred.add_argument("model", help="folder with model.safetensors and model.json (a run folder, or an export)")
    pred.add_argument("dataset")
    pred.add_argument("out", help="folder of <target>__<template>.ply (for godeform eval --method predictions:OUT)")
    pred.add_argument("--selection", default="random", help="random, or the retrieved-templates JSON of godeform eval")
    pred.add_argument("--switch", action="append", default=[], metavar="NAME=false", help="a test-time ablation switch (view_aggregation, multi_view_template, primary_view_selection, primary_view_query)")
    pred.add_argument("--steps", type=int, default=1)
    pred.add_argument("--unlabelled", action="store_true", help="show every template without its part labels (a network with a part-label input then takes its unknown-part path, as for a user's mesh)")
    pred.add_argument("--threads", type=int, metavar="N")
    args = parser.parse_args(argv)
    try:
        if args.command == "config":
            sys.stdout.write(TrainConfig().to_json())
        elif args.command == "export":
            weights, config = export_checkpoint(args.checkpoint, args.out)
            print(f"{weights}\n{config}")
        elif args.command == "average":
            weights, config = average(Path(args.a), Path(args.b), args.weight, Path(args.out))
            print(f"{weights}\n{config}")
        elif args.command == "predict":
            if args.threads is not None:
                torch.set_num_threads(args.threads)
            switches = {}
            for item in args.switch:
                name, sep, value = item.partition("=")
                if not sep or value not in ("true", "false"):
                    raise ValueError(f"--switch {item!r}: expected NAME=true or NAME=false")
                switches[name] = value == "true"
            folder = Path(args.model)
            model = load_network(folder / "model.safetensors", folder / "model.json", switches)
            dataset = Dataset(args.dataset, model.config)
            written = predict(model, dataset, pairs(dataset, args.selection), args.out, steps=args.steps, labels=not args.unlabelled)
            print(f"{written} predictions written to {args.out}")
        else:
            if args.threads is not None:
                torch.set_num_threads(args.threads)
            train(args.dataset, args.run, _config(args), resume=args.resume, stop_after=args.stop_after, device=args.device)
    except (DatasetError, CheckpointError, SafetensorError, WeightsError, ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

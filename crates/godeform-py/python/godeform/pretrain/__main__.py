"""``python -m godeform.pretrain``: pretrain, export and check the tiny image encoder.

    python -m godeform.pretrain run DATASET RUN [--steps N] [--batch-size B] [--lr LR]
                                   [--seed S] [--model tiny|CONFIG.json] [--no-jitter]
                                   [--white-background SHARE]
                                   [--categories all|A,B,...] [--parts] [--init ENCODER]
                                   [--resume] [--stop-after N] [--max-minutes M]
                                   [--threads N] [--checkpoint-minutes M] [--log-every N]
    python -m godeform.pretrain export RUN OUT          # from RUN's latest checkpoint
    python -m godeform.pretrain evaluate RUN DATASET [--format text|json]

Exit codes: 0 done (or stopped as asked, resumable), 2 an error (the message names the file
or field).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from .data import DataError, dataset_categories, dataset_parts
from .trainer import CheckpointError, Jitter, PretrainConfig, load_checkpoint, model_from_checkpoint, train


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m godeform.pretrain", description="Pretrain the tiny image encoder on a godeform dataset's renders.")
    sub = parser.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="train (or resume) a run")
    r.add_argument("dataset")
    r.add_argument("run", help="run folder (checkpoints, logs, the export)")
    defaults = PretrainConfig()
    for name, kind in (("steps", int), ("batch_size", int), ("lr", float), ("seed", int), ("model", str), ("warmup_steps", int)):
        r.add_argument("--" + name.replace("_", "-"), type=kind, default=None, help=f"default {getattr(defaults, name)}")
    r.add_argument("--categories", default=None, help="comma-separated categories to train on, or 'all' for every category of the dataset (default: the seen ones)")
    r.add_argument("--init", default=None, metavar="ENCODER", help="start from these encoder weights (encoder.safetensors or an export folder) instead of the seeded initialisation")
    r.add_argument("--parts", action="store_true", help="add the part head: its classes are every category/part name of the trained categories in the dataset's parts.json files")
    r.add_argument("--no-jitter", action="store_true", help="no colour jitter")
    r.add_argument("--white-background", type=float, default=None, metavar="SHARE", help="share of images put on white by their mask after the jitter, as deform --mask shows a photo (default 0)")
    r.add_argument("--resume", action="store_true", help="continue the run in RUN from its checkpoint, with its stored settings")
    r.add_argument("--stop-after", type=int, default=None, metavar="N", help="stop (checkpointed) after N steps of this call")
    r.add_argument("--max-minutes", type=float, default=None, metavar="M", help="stop (checkpointed) after M minutes")
    r.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's, on --resume the run's own count, which gives identical bits)")
    r.add_argument("--checkpoint-minutes", type=float, default=5.0)
    r.add_argument("--log-every", type=int, default=10)
    e = sub.add_parser("export", help="export the encoder of RUN's latest checkpoint")
    e.add_argument("run")
    e.add_argument("out")
    v = sub.add_parser("evaluate", help="the quality check on a held-out dataset")
    v.add_argument("run")
    v.add_argument("dataset")
    v.add_argument("--format", choices=("text", "json"), default="text")
    v.add_argument("--threads", type=int, default=None)
    args = parser.parse_args(argv)
    try:
        if args.command == "run":
            changes = {k: getattr(args, k) for k in ("steps", "batch_size", "lr", "seed", "model", "warmup_steps") if getattr(args, k) is not None}
            if args.white_background is not None:
                changes["white_background"] = args.white_background
            if args.no_jitter:
                changes["jitter"] = Jitter(0.0, 0.0, 0.0, 0.0)
            if args.categories is not None:
                changes["categories"] = dataset_categories(args.dataset) if args.categories == "all" else tuple(c for c in args.categories.split(",") if c)
            if args.parts:
                changes["parts"] = dataset_parts(args.dataset, changes.get("categories", defaults.categories))
                if not changes["parts"]:
                    raise DataError(f"{args.dataset}: --parts, but no shape of the trained categories has part labels (parts.json)")
            if args.init is not None:
                changes["init"] = str(Path(args.init).resolve())
            if args.resume and changes:
                raise CheckpointError(f"--resume takes the run's stored settings; do not pass {', '.join('--' + k.replace('_', '-') for k in changes)}")
            config = None if args.resume else dataclasses.replace(defaults, **changes)
            train(config, args.dataset, args.run, resume=args.resume, stop_after=args.stop_after, max_minutes=args.max_minutes,
                  threads=args.threads, checkpoint_minutes=args.checkpoint_minutes, log_every=args.log_every)
        elif args.command == "export":
            from .export import export_encoder

            state = load_checkpoint(args.run)
            model, c = model_from_checkpoint(state)
            export_encoder(model.encoder, args.out, {"godeform.pretrained_steps": str(state["step"]), "godeform.pretrain_seed": str(c.seed)})
            print(f"exported the encoder at step {state['step']}/{c.steps} to {args.out} (encoder.safetensors, hf/)")
        else:
            import torch

            from .evaluate import evaluate, format_report

            if args.threads:
                torch.set_num_threads(args.threads)
            report = evaluate(args.run, args.dataset)
            print(json.dumps(report, indent=2) if args.format == "json" else format_report(report))
    except (CheckpointError, DataError, ValueError, FileNotFoundError) as err:
        print(f"godeform.pretrain: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())

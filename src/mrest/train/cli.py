"""``mrest train --data D --preset {paper,cpu} --out RUN [--set key=value ...]``."""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    from mrest.configs import PRESETS

    p = sub.add_parser(
        "train", help="behaviour-clone an MResT policy on a recorded dataset",
        description="Train the MResT policy. Overrides are typed by the config dataclasses, "
                    "e.g. --set train.epochs=3 --set policy.wrist_widths=16,32,64 "
                    "--set policy.wrist_blocks=2,2,2 "
                    "--set vlm.backend=hf-clip. Re-running with the same --out resumes from "
                    "the last checkpoint. Under torchrun (torchrun --nproc_per_node N -m "
                    "mrest train ...) it trains data-parallel: train.batch_size is the global "
                    "batch, split across the processes (docs/distributed.md).")
    p.add_argument("--data", required=True, help="dataset directory (mrest multi-rate store)")
    p.add_argument("--preset", choices=PRESETS, default="cpu", help="config preset")
    p.add_argument("--out", required=True, help="run directory (checkpoint, logs, cache)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="config override (repeatable)")
    p.add_argument("--vlm-path", default=None, help="local VLM weights directory (vlm.path)")
    p.add_argument("--no-resume", action="store_true",
                   help="start from scratch even if --out has a checkpoint")
    p.add_argument("--print-config", action="store_true",
                   help="print the resolved config as JSON and exit")
    p.add_argument("--quiet", action="store_true", help="no progress bar or log lines")
    p.add_argument("--eval-every", type=int, default=0, metavar="N",
                   help="the paper's protocol: evaluate on the train tasks every N epochs "
                        "(paper: 4; 0 = off) and report the mean of the best --eval-best-k")
    p.add_argument("--eval-episodes", type=int, default=20, metavar="K",
                   help="rollouts per task at each protocol evaluation (paper: 20)")
    p.add_argument("--eval-best-k", type=int, default=5, metavar="K",
                   help="protocol summary: mean of the K best mean-success values (paper: 5)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from mrest.cli import UserError
    from mrest.configs import apply_overrides, preset

    overrides = list(args.overrides)
    if args.vlm_path:
        overrides.append(f"vlm.path={args.vlm_path}")
    try:
        cfg = apply_overrides(preset(args.preset), overrides)
    except ValueError as e:
        raise UserError(f"--set: {e}" if args.overrides else str(e)) from None
    if args.print_config:
        print(json.dumps(cfg.to_dict(), indent=1))
        return 0
    if not Path(args.data).is_dir():
        raise UserError(f"--data {args.data!r} is not a directory")
    if cfg.vlm.path is not None and not Path(cfg.vlm.path).is_dir():
        flag = "--vlm-path" if args.vlm_path else "--set vlm.path"
        raise UserError(f"{flag} {cfg.vlm.path!r} is not a directory")
    if args.eval_every < 0:
        raise UserError(f"--eval-every must be >= 0 (0 = off), got {args.eval_every}")
    if args.eval_every > 0:
        for flag, v in (("--eval-episodes", args.eval_episodes),
                        ("--eval-best-k", args.eval_best_k)):
            if v < 1:
                raise UserError(f"{flag} must be >= 1 with --eval-every, got {v}")
    from mrest.outputs import check_output_dir
    from mrest.train.loop import check_device

    check_output_dir(args.out, "train")
    check_device(cfg.train.device)
    from mrest.data.errors import DatasetError
    from mrest.data.store import Dataset

    try:
        episodes = Dataset.open(args.data, validate=False).episodes
    except DatasetError as e:
        raise UserError(str(e)) from None
    if not any(getattr(e, "split", "train") == "train" for e in episodes):
        raise UserError(f"--data {args.data!r} has no episodes in split 'train' (it has "
                        f"{len(episodes)} episodes); record some with mrest collect")

    from mrest.models.vlm.hf_clip import VLMWeightsNotFound
    from mrest.train.loop import train

    epoch_end, protocol = None, None
    if args.eval_every > 0:
        from mrest.data.store import Dataset
        from mrest.eval.protocol import TrainingEvalConfig, TrainingEvalProtocol

        suite = Dataset.open(args.data, validate=False).suite.get("name", "")
        protocol = TrainingEvalProtocol(
            suite, TrainingEvalConfig(every_epochs=args.eval_every,
                                      episodes_per_task=args.eval_episodes,
                                      best_k=args.eval_best_k),
            out_dir=Path(args.out) / "protocol")

        def epoch_end(done: int, policy) -> None:
            protocol.maybe_evaluate(done, policy, final=done == cfg.train.epochs)
    try:
        res = train(cfg, args.data, args.out, resume=not args.no_resume, quiet=args.quiet,
                    epoch_end=epoch_end)
    except (DatasetError, VLMWeightsNotFound) as e:
        raise UserError(str(e)) from None
    if not args.quiet and res.rank == 0:  # under torchrun, rank 0 reports for all
        print(json.dumps({"checkpoint": str(res.checkpoint), "epochs": res.epochs_done,
                          "steps": res.steps, "loss": res.last_loss,
                          "samples_per_s": round(res.samples_per_s, 1)}))
        if protocol is not None:
            print(json.dumps({"protocol": protocol.summary()}, default=str))
    return 0

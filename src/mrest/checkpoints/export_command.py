"""``mrest export-model``: a checkpoint as a model folder (config.json, model.safetensors,
README.md model card, eval_results.json); see :mod:`mrest.checkpoints.pretrained`."""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export-model", help="write a checkpoint as a model folder with a model card",
        description="Write a trained checkpoint as a Hugging Face-style model folder: "
        "config.json + model.safetensors (the checkpoint's weights, byte for byte) + a "
        "README.md model card stating the suite, streams and rates, stage chain, training "
        "data size and the given evaluations with their Wilson 95%% intervals. Local only: "
        "publishing is `mrest push-model`.")
    p.add_argument("--checkpoint", required=True,
                   help="checkpoint directory, run directory or model folder")
    p.add_argument("--eval", dest="evals", nargs="+", default=[], metavar="EVAL_DIR",
                   help="`mrest eval --out` directories (or eval.json files) of this checkpoint")
    p.add_argument("--out", required=True, help="the model folder to write (new or empty)")
    p.add_argument("--data", default=None,
                   help="the training dataset, if not at the path the checkpoint recorded")
    p.add_argument("--name", default=None, help="the card's title (default: the folder name)")
    p.add_argument("--dataset-id", default=None,
                   help="the card's `datasets` entry, e.g. a Hub dataset id (default: the "
                   "training dataset's directory name)")
    p.add_argument("--license", default=None, help="license id for the card (default: none)")
    p.add_argument("--force", action="store_true",
                   help="replace --out if it is a model folder mrest wrote")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from mrest.checkpoints.pretrained import save_pretrained

    out = save_pretrained(args.checkpoint, args.out, evals=args.evals, data=args.data,
                          name=args.name, dataset_id=args.dataset_id, license=args.license,
                          overwrite=args.force)
    print(f"wrote model folder {out} (config.json, model.safetensors, README.md, "
          f"eval_results.json; {len(args.evals)} evaluation(s) in the card)")
    return 0

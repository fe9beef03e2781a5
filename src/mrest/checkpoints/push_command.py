"""``mrest push-model``: publish a model folder to the Hugging Face Hub (the only mrest
command that uses the network); see :mod:`mrest.checkpoints.hub`."""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "push-model", help="publish a model folder to the Hugging Face Hub",
        description="Upload a folder written by `mrest export-model` to a Hub model "
        "repository (created if missing). Needs huggingface_hub (pip install 'mrest[hub]') "
        "and a token (hf auth login, HF_TOKEN or --token).")
    p.add_argument("folder", help="the model folder")
    p.add_argument("--repo-id", required=True, help="OWNER/NAME of the Hub model repository")
    p.add_argument("--private", action="store_true", help="create the repository private")
    p.add_argument("--token", default=None, help="Hub token (default: HF_TOKEN or the login)")
    p.add_argument("--message", default=None, help="commit message")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from mrest.checkpoints.hub import push_to_hub

    url = push_to_hub(args.folder, args.repo_id, private=args.private, token=args.token,
                      commit_message=args.message)
    print(f"pushed {args.folder} to {url}")
    return 0

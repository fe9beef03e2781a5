"""``mrest pretrain-vlm``: build the ``mini`` VLM backend (render, caption, train, evaluate)."""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "pretrain-vlm",
        help="pretrain the offline mini VLM on rendered scenes (default: minutes on 2 cores)",
        description="Render a broad caption corpus from the object library, train the mini "
                    "image tower contrastively against the frozen MiniLM text encoder, "
                    "evaluate on held-out colour x shape combinations and paraphrases, and "
                    "save safetensors + config.json (+ report.json) into --out.")
    p.add_argument("--out", default=None,
                   help="output directory (default: the cache directory that "
                        "`build_backbone('mini')` reads, $MREST_CACHE/vlm/mini-<hash>)")
    p.add_argument("--preset", default="default", help="tiny | default | large")
    p.add_argument("--steps", type=int, default=None, help="override the preset's steps")
    p.add_argument("--n-train", type=int, default=None, help="override training scenes")
    p.add_argument("--seed", type=int, default=None, help="override the seed")
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads (default: auto, the idle cores)")
    p.add_argument("--force", action="store_true", help="overwrite a non-empty --out")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bars")
    p.set_defaults(func=run)


def _summary(report: dict) -> str:
    m = report["metrics"]
    held, seen = m["heldout_pairs"], m["seen_pairs"]
    r, rp = held["retrieval"], held["retrieval_paraphrase"]
    rph = held["retrieval_paraphrase_phrasing_only"]
    return "\n".join([
        f"held-out colour x shape pairs, gallery {r['gallery']} (chance {r['chance']:.3f}):",
        f"  retrieval top-1 image->text {r['image_to_text_top1']:.3f}  "
        f"text->image {r['text_to_image_top1']:.3f}",
        f"  held-out phrasing only      {rph['image_to_text_top1']:.3f}  "
        f"text->image {rph['text_to_image_top1']:.3f}",
        f"  + held-out synonyms         {rp['image_to_text_top1']:.3f}  "
        f"text->image {rp['text_to_image_top1']:.3f}",
        f"  colour-swap binding {held['binding_colour_swap']['accuracy']:.3f}  "
        f"relation-flip {held['binding_relation_flip']['accuracy']:.3f} (chance 0.5)",
        f"  region localisation {held['localisation']['accuracy']:.3f} "
        f"(paraphrased {held['localisation_paraphrase']['accuracy']:.3f}; caption-agnostic "
        f"{held['localisation']['caption_agnostic']:.3f}, chance "
        f"{held['localisation']['chance']:.3f})",
        f"  object-caption match {held['object_caption_match']['accuracy']:.3f} "
        f"(paraphrased {held['object_caption_match_paraphrase']['accuracy']:.3f}, "
        f"chance {held['object_caption_match']['chance']:.3f})",
        f"seen pairs: retrieval top-1 image->text {seen['retrieval']['image_to_text_top1']:.3f}",
        f"time: {report['timings']['total_s']:.0f} s  ({report['timings']})",
    ])


def run(args: argparse.Namespace) -> int:
    import os
    from pathlib import Path

    os.environ.setdefault("MUJOCO_GL", "egl")
    from mrest.cli import UserError
    from mrest.pretrain.config import PRESETS, pretrain_preset

    if args.preset not in PRESETS:
        raise UserError(f"unknown preset {args.preset!r}; choose from {sorted(PRESETS)}")
    overrides = {k: v for k, v in (("steps", args.steps), ("n_train", args.n_train),
                                   ("seed", args.seed), ("threads", args.threads))
                 if v is not None}
    for k, v in overrides.items():
        if v < (0 if k in ("seed", "threads") else 1):
            raise UserError(f"--{k.replace('_', '-')} must be positive, got {v}")
    cfg = pretrain_preset(args.preset, **overrides)
    if args.out is None:
        from mrest.models.vlm.mini import cache_root

        out = cache_root() / "vlm" / f"mini-{cfg.recipe_hash()}"
    else:
        out = Path(args.out)
    from mrest.outputs import check_output_dir, write_marker

    if out.is_dir() and any(out.iterdir()) and not args.force:
        raise UserError(f"--out {str(out)!r} exists and is not empty (use --force to overwrite "
                        "a VLM mrest built there)")
    check_output_dir(out, "vlm")  # --force overwrites only a VLM mrest built

    from mrest.pretrain.pipeline import pretrain_mini

    report = pretrain_mini(cfg, out, progress=not args.no_progress)
    write_marker(out, "vlm")
    print(_summary(report))
    print(f"wrote {out}/weights.safetensors, config.json, report.json")
    return 0

"""The pretrained mini VLM vs the same tower with random weights, side by side (JSON).

Both are scored on the same held-out renders (colour x shape pairs never in training captions):
retrieval top-1, paraphrase retrieval, binding, localisation, object-caption match. Also the
cost of ``image_features`` (the slow stage's backbone call) at batch 1 and 32.

    nice -n 10 .venv/bin/python benchmarks/vlm_mini.py            # the default build
    nice -n 10 .venv/bin/python benchmarks/vlm_mini.py --path DIR --n-eval 300
"""

from __future__ import annotations

import argparse
import json
import os
import time


def _ms_per_call(fn, reps: int) -> float:
    fn()
    t = time.perf_counter()
    for _ in range(reps):
        fn()
    return (time.perf_counter() - t) / reps * 1e3


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--path", default=None, help="mini build directory (default: the default)")
    p.add_argument("--n-eval", type=int, default=None, help="held-out scenes (default: build's)")
    p.add_argument("--seed", type=int, default=None, help="corpus seed (default: the build's "
                   "own held-out set, whose captions are in the text cache)")
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    from mrest.models.vlm.mini import MiniVLM, load_mini
    from mrest.models.vlm.mini_text import MiniLMTextEncoder
    from mrest.pretrain.corpus import render_corpus
    from mrest.pretrain.default_build import ensure_mini_backbone
    from mrest.pretrain.evaluate import evaluate_corpus
    from mrest.pretrain.pipeline import TextBank, _corpus_texts
    from mrest.pretrain.render import CorpusRenderer
    from mrest.pretrain.scenes import SceneRanges

    torch.set_num_threads(args.threads)
    path = args.path or ensure_mini_backbone().path
    trained = load_mini(path)
    pre = trained.meta["pretrain"]
    n_eval = args.n_eval or pre["n_eval"]
    seed = args.seed if args.seed is not None else pre["seed"] * 1000 + 2
    ranges = SceneRanges(**{k: tuple(v) if isinstance(v, list) else v
                            for k, v in pre["scenes"].items()})
    renderer = CorpusRenderer(trained.image_size, copies=ranges.max_objects)
    corpus = render_corpus(renderer, n_eval, seed, True, trained.cfg.grid, ranges,
                           eval_captions=True)
    renderer.close()
    bank = TextBank(MiniLMTextEncoder, _corpus_texts(corpus), progress=False)
    torch.manual_seed(0)
    random = MiniVLM(trained.cfg).freeze()

    out = {"path": str(path), "n_eval": n_eval, "seed": seed,
           "threads": torch.get_num_threads(), "loadavg_1min": round(os.getloadavg()[0], 2)}
    for name, model in (("pretrained", trained), ("random_init", random)):
        def text(texts, model=model):
            with torch.no_grad():
                return model.heads.text_embedding(bank.raw(list(texts)))

        m = evaluate_corpus(model, corpus, text, pre["gallery"])
        out[name] = {
            "retrieval_i2t_top1": m["retrieval"]["image_to_text_top1"],
            "retrieval_t2i_top1": m["retrieval"]["text_to_image_top1"],
            "paraphrase_i2t_top1": m["retrieval_paraphrase"]["image_to_text_top1"],
            "paraphrase_t2i_top1": m["retrieval_paraphrase"]["text_to_image_top1"],
            "binding_colour_swap": m["binding_colour_swap"]["accuracy"],
            "binding_relation_flip": m["binding_relation_flip"]["accuracy"],
            "localisation": m["localisation"]["accuracy"],
            "localisation_caption_agnostic": m["localisation"]["caption_agnostic"],
            "object_caption_match": m["object_caption_match"]["accuracy"],
        }
    out["chance"] = {"retrieval": 1 / pre["gallery"], "binding": 0.5,
                     "localisation": m["localisation"]["chance"],
                     "object_caption_match": m["object_caption_match"]["chance"]}
    s = trained.image_size
    with torch.no_grad():
        out["image_features_ms"] = {
            f"batch{b}": round(_ms_per_call(
                lambda b=b: trained.image_features(torch.rand(b, 3, s, s)), 10), 2)
            for b in (1, 32)}
    out["ratio_retrieval_vs_random"] = round(
        out["pretrained"]["retrieval_i2t_top1"]
        / max(out["random_init"]["retrieval_i2t_top1"], 1e-9), 2)
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()

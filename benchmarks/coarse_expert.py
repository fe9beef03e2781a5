"""Expert success on every MT-Coarse split (JSON). Cameras are blanked: physics is unchanged.

    nice -n 10 .venv/bin/python benchmarks/coarse_expert.py --episodes 100
"""

from __future__ import annotations

import argparse
import json


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--suite", default="coarse")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--splits", nargs="+",
                   default=["train", "heldout-visual", "heldout-geometry"])
    args = p.parse_args()
    import mrest.envs  # noqa: F401
    from mrest.envs.expert_eval import evaluate_expert

    out = []
    for split in args.splits:
        r = evaluate_expert(args.suite, split, args.episodes, args.seed, blank_cameras=True)
        out.append(r)
        print(json.dumps({k: v for k, v in r.items() if k != "failures"}), flush=True)
    print(json.dumps({"results": out}))


if __name__ == "__main__":
    main()

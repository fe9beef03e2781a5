"""``mrest eval``: roll out a checkpoint on a suite split and write ``eval.json`` + ``eval.md``."""

from __future__ import annotations

import argparse

from mrest.eval.seeds import SEED_SETS


def _int_list(text: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"expected comma-separated episode numbers, got "
                                         f"{text!r}") from e


def add_parser(sub: argparse._SubParsersAction) -> None:
    from mrest.distributed.backend import add_backend_arguments

    p = sub.add_parser("eval", help="evaluate a checkpoint on a suite split (success per task)",
                       description="Roll out a policy on every task of a suite split, each "
                       "stage at its own rate on the virtual clock of the shared schedule.")
    p.add_argument("--checkpoint", required=True,
                   help="checkpoint directory (policy.json + policy.safetensors) or run dir")
    p.add_argument("--suite", required=True, help="suite name, e.g. coarse")
    p.add_argument("--split", default="train",
                   help="train, heldout-visual or heldout-geometry (default train)")
    p.add_argument("--episodes-per-task", type=int, default=20, help="rollouts per task")
    p.add_argument("--workers", type=int, default=1,
                   help="parallel rollout processes (same numbers as one worker)")
    add_backend_arguments(p)
    p.add_argument("--out", required=True, help="output directory for eval.json and eval.md")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed (episode seeds)")
    p.add_argument("--seeds", dest="seed_set", default="validation", choices=SEED_SETS,
                   help="episode seed range: 'validation' to choose between variants, 'test' "
                        "to report (disjoint; default %(default)s)")
    p.add_argument("--latency-ms", nargs="+", default=[], metavar="STAGE=MS",
                   help="latency-aware setting: per-stage output latency, e.g. slow=120 mid=8")
    p.add_argument("--latency-profile", default=None, metavar="METRICS_JSON",
                   help="take per-stage p50 latency from a runtime metrics JSON (mrest run)")
    p.add_argument("--video-episodes", type=_int_list, default=[], metavar="I,J",
                   help="positions in the episode list (task-major) to render as MP4")
    p.add_argument("--tasks", nargs="+", default=None, help="evaluate only these tasks")
    p.add_argument("--max-steps", type=int, default=None,
                   help="cap control steps per episode (quick checks)")
    p.add_argument("--chunk-decay", type=float, default=None, metavar="K",
                   help="blend a chunking policy's action chunks with this temporal-ensembling "
                        "decay instead of its config's (ACT's k: weights exp(-k i), oldest "
                        "chunk first; negative favours the newest)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from mrest.eval.evaluate import evaluate
    from mrest.eval.latency import resolve_latency
    from mrest.eval.stats import format_rate
    from mrest.outputs import check_output_dir

    check_output_dir(args.out, "eval")
    latency = resolve_latency(args.latency_ms, args.latency_profile)
    result = evaluate(args.checkpoint, args.suite, args.split, args.episodes_per_task,
                      args.workers, args.seed, args.out, progress=not args.no_progress,
                      latency=latency, video_episodes=args.video_episodes, tasks=args.tasks,
                      max_steps=args.max_steps, seed_set=args.seed_set,
                      backend=args.backend, ray_address=args.ray_address,
                      chunk_decay=args.chunk_decay)
    for task, t in result.per_task.items():
        print(f"  {task:<32} {format_rate(t['successes'], t['episodes'])}")
    print(f"mean success {format_rate(result.successes, len(result.episodes))} "
          f"(Wilson 95%) on {args.suite}/{args.split}, {args.seed_set} seeds; "
          f"wrote {result.json_path} and {result.md_path}")
    for v in result.videos:
        print(f"video {v}")
    return 0

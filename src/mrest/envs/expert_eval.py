"""Run a suite's scripted expert over many seeded episodes and report its success per split."""

from __future__ import annotations

import time
from collections import Counter
from typing import Any

import numpy as np


def episode_seed(base_seed: int, index: int) -> int:
    """The seed of episode ``index`` of a run seeded ``base_seed`` (same for any worker count)."""
    return int(np.random.SeedSequence([int(base_seed), int(index)]).generate_state(1)[0])


def run_expert_episode(env: Any, expert: Any, seed: int) -> dict[str, Any]:
    """One expert episode; returns success, length and what the episode was."""
    env.reset(seed=seed)
    expert.reset(env)
    info: dict[str, Any] = {"is_success": False}
    ticks = 0
    for ticks in range(1, env.max_ticks + 1):  # noqa: B007 (ticks is the episode length)
        _, _, term, trunc, info = env.step(expert.act(env))
        if term or trunc:
            break
    meta = env.episode_meta()
    target = meta.get("objects", [{}])[0] if meta.get("objects") else {}
    return {"seed": seed, "success": bool(info["is_success"]), "ticks": ticks,
            "sim_s": ticks / env.control_hz, "task": env.task,
            "target": {k: v for k, v in target.items() if k != "pose"},
            "phase": getattr(expert, "phase", None)}


def evaluate_expert(suite: str, split: str, episodes: int, base_seed: int = 0,
                    **env_kwargs: Any) -> dict[str, Any]:
    """Success rate of ``suite``'s expert on ``split`` over ``episodes`` seeded episodes."""
    from mrest.envs.suites import make_env, make_expert

    env = make_env(suite, split=split, **env_kwargs)
    expert = make_expert(suite, env)
    t0 = time.perf_counter()
    results = [run_expert_episode(env, expert, episode_seed(base_seed, i))
               for i in range(episodes)]
    wall = time.perf_counter() - t0
    env.close()
    ok = [r for r in results if r["success"]]
    return {
        "suite": suite, "split": split, "episodes": episodes, "base_seed": base_seed,
        "success_rate": len(ok) / max(episodes, 1),
        "by_task": {t: sum(r["success"] for r in results if r["task"] == t) / n
                    for t, n in Counter(r["task"] for r in results).items()},
        "mean_sim_s_success": float(np.mean([r["sim_s"] for r in ok])) if ok else None,
        "wall_s": wall,
        "failures": [r for r in results if not r["success"]],
    }

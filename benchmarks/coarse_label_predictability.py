"""How well MT-Coarse's expert labels can be predicted from what a policy observes, offline.

Rolls the pick-and-place expert out with the quickstart's collection noise (DART 0.2), cameras
off, and records at every control tick an oracle stand-in for perception (the grasp point and
the goal relative to the measured TCP, which a perfect slow/mid stage would supply), the
gripper width, the task, and the commanded-target lead that MT-Coarse's proprio now carries
(``CoarseSim._proprio``). A small MLP is fit on the training episodes' ticks with and without the
lead. ``r2_fit`` is the share of the motion label's variance it explains on the ticks it was fit
on (what is left is ambiguity: the same observation with different labels); ``r2`` and
``stall_while_expert_moves`` (predicted move under 1 mm where the expert moves over 2 mm) are
on held-out episodes (few scenes: they also measure generalisation).

    .venv/bin/python benchmarks/coarse_label_predictability.py --episodes 60

Prints one JSON object; ``r2_fit_without_lead`` vs ``r2_fit_with_lead`` is the claim.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch

from mrest.envs.collect import _action_perturber
from mrest.envs.expert_eval import episode_seed
from mrest.envs.suites.coarse import CoarseEnv
from mrest.envs.suites.coarse_tasks import TASKS


def rollout_features(episodes: int, noise: float, seed: int) -> list[dict[str, np.ndarray]]:
    env = CoarseEnv(blank_cameras=True)
    from mrest.envs.experts.pick_place import PickPlaceExpert

    expert, out = PickPlaceExpert(), []
    for i in range(episodes):
        s = episode_seed(seed, i)
        perturb = _action_perturber(env, s, noise)
        env.reset(seed=s)
        expert.reset(env)
        rows, labels = [], []
        while True:
            st = env.privileged_state()
            a = expert.act(env)
            goal = st["goal_pos"] if st["goal_pos"] is not None else st["start_pos"]
            rel_goal = np.array([goal[0], goal[1], 0.0]) - st["tcp"]
            task = np.eye(len(TASKS))[TASKS.index(st["task"])]
            rows.append(np.concatenate([st["grasp_point"] - st["tcp"], rel_goal,
                                        [st["gripper_width"]], task,
                                        st["tcp_target"] - st["tcp"]]))
            labels.append(a[:3])
            _, _, term, trunc, _ = env.step(perturb(a))
            if term or trunc:
                break
        out.append({"x": np.asarray(rows, np.float32), "y": np.asarray(labels, np.float32)})
    env.close()
    return out


def fit_and_score(train: list[dict], test: list[dict], use_lead: bool, steps: int,
                  seed: int = 0) -> dict[str, float]:
    cols = slice(None) if use_lead else slice(0, -3)
    x = torch.tensor(np.concatenate([e["x"] for e in train])[:, cols])
    y = torch.tensor(np.concatenate([e["y"] for e in train])) * 100.0  # cm per tick
    xt = torch.tensor(np.concatenate([e["x"] for e in test])[:, cols])
    yt = torch.tensor(np.concatenate([e["y"] for e in test])) * 100.0
    mu, sd = x.mean(0), x.std(0) + 1e-6
    torch.manual_seed(seed)
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], 256), torch.nn.ReLU(),
                              torch.nn.Linear(256, 256), torch.nn.ReLU(),
                              torch.nn.Linear(256, 3))
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    for _ in range(steps):
        idx = torch.randint(0, len(x), (256,))
        loss = torch.nn.functional.mse_loss(net((x[idx] - mu) / sd), y[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        pred, pred_fit = net((xt - mu) / sd), net((x - mu) / sd)
    moving = yt.norm(dim=1) > 0.2
    stall = pred.norm(dim=1) < 0.1
    return {"r2_fit": _r2(pred_fit, y), "r2": _r2(pred, yt),
            "stall_while_expert_moves": float((stall & moving).sum() / moving.sum())}


def _r2(pred: torch.Tensor, y: torch.Tensor) -> float:
    return float(1 - ((pred - y) ** 2).sum() / ((y - y.mean(0)) ** 2).sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=60)
    ap.add_argument("--noise", type=float, default=0.2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--steps", type=int, default=10000, help="MLP training steps")
    args = ap.parse_args()
    torch.set_num_threads(1)
    t0 = time.perf_counter()
    eps = rollout_features(args.episodes, args.noise, args.seed)
    cut = int(0.75 * len(eps))
    res = {"episodes": args.episodes, "noise": args.noise,
           "ticks": int(sum(len(e["y"]) for e in eps))}
    for name, use_lead in (("without_lead", False), ("with_lead", True)):
        for k, v in fit_and_score(eps[:cut], eps[cut:], use_lead, args.steps).items():
            res[f"{k}_{name}"] = v
    res["wall_s"] = time.perf_counter() - t0
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()

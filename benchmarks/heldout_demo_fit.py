"""How well a trained policy predicts the expert's labels on demonstrations it never saw, offline.

Teacher-forced (no rollout): every control tick of the held-out demonstrations goes through the
policy exactly as in training (rate-aware batches, the schedule rule, eval mode: no
augmentation), and the prediction is compared with the recorded expert label. Reported for the
training episodes too (a sample of them), so the gap is overfitting and what is left on
training data is capacity or label ambiguity; and, for the gripper, separately on the ticks
within ``--near`` ticks of an expert open/close switch (where the grasp is decided).

    .venv/bin/mrest collect --suite coarse --episodes 30 --seed 777 --action-noise 0.2 \\
        --out /tmp/heldout --workers 2
    .venv/bin/python benchmarks/heldout_demo_fit.py --checkpoint RUN --train-data DATA \\
        --heldout-data /tmp/heldout

Prints JSON: per set, motion MSE (normalised units, as the loss), gripper accuracy overall and
near switches, and how far the policy's own estimates of where things are lie from the truth
(metadata labels, as the auxiliary losses use them): the keypoint tokens' world (x, y) of the
named object and of its goal, per third-person image, and the wrist stage's object-minus-hand
offset, per wrist image, overall and where the object is within 3 cm of the hand (the last
centimetres of a grasp). Medians and 90th percentiles in centimetres.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

import mrest.envs  # noqa: F401  (MUJOCO_GL before mujoco)
from mrest.checkpoints.store import load_policy
from mrest.data.store import Dataset
from mrest.train.data import TrainData
from mrest.train.loop import policy_train_data


def fit_on(policy, data: str, max_episodes: int, near: int, batch: int = 256) -> dict:
    ds = Dataset.open(data, validate=False)
    eps = list(range(min(max_episodes, len(ds.episodes))))
    td = policy_train_data(ds, policy, split=None, episodes=eps)
    items = np.concatenate(td.groups)
    mse, correct, total, near_ok, near_n = 0.0, 0, 0, 0, 0
    gi = policy.normalizer.discrete_gripper
    errs: dict[str, list[np.ndarray]] = {"object_xy": [], "goal_xy": [], "wrist_offset": [],
                                         "wrist_offset_within_3cm": []}
    for i in range(0, len(items), batch):
        b = td.make_batch(items[i:i + batch].tolist())
        with torch.no_grad():
            parts = policy.batch_parts(b)
            raw = parts[policy.head_stage]["raw"]
            _localisation_errors(policy, b, parts, errs)
        raw = raw.view(len(raw), policy.horizon, policy.action_dim)[:, 0]
        act = b.action if b.action.dim() == 2 else b.action[:, 0]
        target = policy.normalizer.normalize(policy.action_stream, act)
        cont = [d for d in range(policy.action_dim) if d != gi]
        mse += float(((raw[:, cont] - target[:, cont]) ** 2).mean(1).sum())
        total += len(raw)
        if gi is not None:
            hi = float(policy.normalizer.gripper_values[1])
            ok = ((raw[:, gi] > 0) == (act[:, gi] >= hi - 1e-6)).numpy()
            correct += int(ok.sum())
            sw = _near_switch(td, items[i:i + batch], near)
            near_ok += int(ok[sw].sum())
            near_n += int(sw.sum())
    return {"episodes": len(eps), "ticks": total, "motion_mse": mse / total,
            "gripper_acc": correct / total if gi is not None else None,
            "gripper_acc_near_switch": near_ok / near_n if near_n else None,
            "near_switch_ticks": near_n,
            "localisation_cm": {k: _summary_cm(v) for k, v in errs.items()}}


def _localisation_errors(policy, b, parts, errs: dict[str, list[np.ndarray]]) -> None:
    """Append per-row errors (m) of the keypoint tokens and the wrist offset to ``errs``."""
    from mrest.models.policy import WRIST_OFFSET_SCALE_M

    k = policy.n_keypoints
    if k and b.keypoints is not None and b.keypoint_valid is not None:
        xy = policy.keypoint_head(parts[policy.vlm_stage]["tokens"][:, -k:])   # (Bv, K, 2)
        e = (xy - b.keypoints[:, :k]).norm(dim=-1).numpy()                      # (Bv, K)
        v = b.keypoint_valid[:, :k].numpy()
        errs["object_xy"].append(e[v[:, 0], 0])
        if k > 1:
            errs["goal_xy"].append(e[v[:, 1], 1])
    if policy.wrist_offset is not None and b.wrist_offset is not None:
        fused = parts[policy.wrist_stage]["fused"]
        pred = policy.wrist_offset(fused[:, 1]) * WRIST_OFFSET_SCALE_M           # (Bw, 2)
        e = (pred - b.wrist_offset).norm(dim=-1).numpy()
        v = b.wrist_offset_valid.numpy()
        near = b.wrist_offset.norm(dim=-1).numpy() < 0.03
        errs["wrist_offset"].append(e[v])
        errs["wrist_offset_within_3cm"].append(e[v & near])


def _summary_cm(chunks: list[np.ndarray]) -> dict[str, float] | None:
    e = np.concatenate(chunks) if chunks else np.zeros(0)
    if not e.size:
        return None
    return {"n": int(e.size), "median": round(float(np.median(e)) * 100, 2),
            "p90": round(float(np.percentile(e, 90)) * 100, 2)}


def _near_switch(td: TrainData, items: np.ndarray, near: int) -> np.ndarray:
    out = np.zeros(len(items), bool)
    for r, it in enumerate(td.sampler.__getitems__(items.tolist())):
        acts = td._vectors[(it["episode"], td.action_stream)][:, -1]
        sw = np.flatnonzero(np.diff(np.sign(acts)) != 0)
        out[r] = bool(len(sw)) and int(np.abs(sw - it["action_idx"]).min()) <= near
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--train-data", required=True)
    ap.add_argument("--heldout-data", required=True)
    ap.add_argument("--episodes", type=int, default=30, help="episodes per set")
    ap.add_argument("--near", type=int, default=10, help="ticks around a gripper switch")
    args = ap.parse_args()
    torch.set_num_threads(1)
    policy = load_policy(args.checkpoint).eval()
    print(json.dumps({"checkpoint": args.checkpoint,
                      "train": fit_on(policy, args.train_data, args.episodes, args.near),
                      "heldout": fit_on(policy, args.heldout_data, args.episodes, args.near)},
                     indent=1))


if __name__ == "__main__":
    main()

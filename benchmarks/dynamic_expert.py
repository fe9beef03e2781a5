"""MT-Dynamic needs fast reaction: expert success at 75 Hz vs 20 Hz vs 5 Hz contact reaction.

The same scripted expert runs on the same seeds three times: updating at every 75 Hz control
tick, and with its observations refreshed only at 20 Hz and at 5 Hz (held in between, action
held at the control rate). Cameras are rendered tiny (the expert uses privileged state).
Prints one JSON object.

    nice -n 10 .venv/bin/python benchmarks/dynamic_expert.py --episodes 100
"""

from __future__ import annotations

import argparse
import json
import os
import time
from dataclasses import replace

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from mrest.envs.experts.dynamic import DynamicExpertConfig  # noqa: E402
from mrest.envs.experts.dynamic_eval import DynamicEnvExpert, run_expert_episode  # noqa: E402
from mrest.envs.robot.ballbot import BallbotConfig  # noqa: E402
from mrest.envs.robot.ballbot_task import DynamicTaskConfig  # noqa: E402
from mrest.envs.suites.dynamic import DynamicEnv, DynamicEnvConfig  # noqa: E402


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--rates", default="75,20,5", help="expert update rates (Hz); 75 = full")
    p.add_argument("--seed", type=int, default=0, help="first episode seed")
    p.add_argument("--image-size", type=int, default=16)
    p.add_argument("--window-rates", default="",
                   help="also run these rates with a force-torque history window: the expert "
                        "sees every FT sample since its previous update, not just the latest")
    p.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                   help="override a config field for a what-if run: expert.dash_speed=0.7, "
                        "task.block_mass=0.06, ball.gripper_kp=250 (values are JSON)")
    args = p.parse_args(argv)
    task, ball, cfg = DynamicTaskConfig(), BallbotConfig(), DynamicExpertConfig()
    for item in args.set:
        key, _, value = item.partition("=")
        group, _, name = key.partition(".")
        val = json.loads(value)
        val = tuple(val) if isinstance(val, list) else val
        if group == "expert":
            cfg = replace(cfg, **{name: val})
        elif group == "task":
            task = replace(task, **{name: val})
        elif group == "ball":
            ball = replace(ball, **{name: val})
        else:
            p.error(f"--set {item}: group must be expert, task or ball")
    task = replace(task, ball=ball)
    env = DynamicEnv(image_size=(args.image_size, args.image_size),
                     config=DynamicEnvConfig(task=task))
    seeds = list(range(args.seed, args.seed + args.episodes))
    out: dict = {"benchmark": "dynamic_expert", "episodes": args.episodes,
                 "seeds": [seeds[0], seeds[-1]], "overrides": args.set, "rates": {}}
    runs = [(float(r), False) for r in args.rates.split(",") if r]
    runs += [(float(r), True) for r in args.window_rates.split(",") if r]
    for rate, window in runs:
        t0 = time.perf_counter()
        hz = None if rate >= env.control_hz else rate
        eps = [run_expert_episode(env, DynamicEnvExpert(cfg, update_hz=hz, ft_window=window), s)
               for s in seeds]
        key = f"{rate:g}" + ("+ft_window" if window else "")
        delays = [1e3 * (e.detected_s - e.first_contact_s) for e in eps
                  if e.detected_s is not None and e.first_contact_s is not None]
        out["rates"][key] = {
            "success_rate": float(np.mean([e.success for e in eps])),
            "n_success": int(sum(e.success for e in eps)),
            "robot_fell": int(sum(e.robot_fell for e in eps)),
            "no_contact": int(sum(e.first_contact_s is None for e in eps)),
            "detect_delay_ms_mean": float(np.mean(delays)) if delays else None,
            "detect_delay_ms_p90": float(np.percentile(delays, 90)) if delays else None,
            "median_max_block_tilt_deg": float(np.median([e.max_block_tilt_deg for e in eps])),
            "failed_seeds": [e.seed for e in eps if not e.success],
            "wall_s": round(time.perf_counter() - t0, 1),
        }
        print(json.dumps({"rate": key, **out["rates"][key]}), flush=True)
    full, slow = (out["rates"].get(k, {}).get("success_rate") for k in ("75", "20"))
    if full is not None and slow is not None:
        out["success_gap_75_minus_20"] = full - slow
    print(json.dumps(out))
    env.close()
    return out


if __name__ == "__main__":
    main()

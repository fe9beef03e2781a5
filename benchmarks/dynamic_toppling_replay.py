"""Replay videos of MT-Dynamic: the same episode with 75 Hz and with 5 Hz / 20 Hz contact reaction.

Records one seed with the expert at each rate into a small dataset (``<out>/dataset``) and
renders each episode with ``mrest replay``'s writer (third-person | turret | force-torque
trace). In the slow-reaction videos the block is pushed over after the palm touches it.
Prints one JSON object.

    nice -n 10 .venv/bin/python benchmarks/dynamic_toppling_replay.py --out /tmp/dyn_replay
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

from mrest.data.store import DatasetWriter  # noqa: E402
from mrest.envs.collect import record_episode  # noqa: E402
from mrest.envs.experts.dynamic_eval import DynamicEnvExpert  # noqa: E402
from mrest.envs.replay import write_replay  # noqa: E402
from mrest.envs.suites.dynamic import DynamicEnv  # noqa: E402


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="/tmp/mrest_dynamic_replay")
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--rates", default="75,20,5")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    env = DynamicEnv(preset="small")
    streams = list(env.stream_specs.values())
    meta = {"name": "dynamic", **env.suite_metadata()}
    result: dict = {"seed": args.seed, "videos": {}}
    with DatasetWriter.open_or_create(out / "dataset", streams, meta) as writer:
        first = writer.num_episodes
        for i, rate in enumerate(float(r) for r in args.rates.split(",")):
            expert = DynamicEnvExpert(update_hz=None if rate >= env.control_hz else rate)
            rec = record_episode(env, expert, args.seed, attempt=i)
            tilt = env.sim.block_tilt_deg(env.layout.target)
            with writer.episode(rec.instruction, rec.split, rec.task,
                                {**rec.meta, "expert_update_hz": rate}) as ep:
                for name, t in rec.times.items():
                    ep.add_many(name, t, rec.data[name])
                ep.commit(rec.t_end_ns)
            video = out / f"seed{args.seed}_{rate:g}hz.mp4"
            write_replay(str(out / "dataset"), first + i, str(video))
            result["videos"][f"{rate:g}"] = {"path": str(video), "success": rec.success,
                                              "final_block_tilt_deg": round(tilt, 1)}
    env.close()
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    main()

"""A chunking policy through the runtime's buffers: the stepper hands out chunk entries by
control time, and ``mrest run`` drives it on the wall clock."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from mrest.checkpoints.store import load_policy
from mrest.cli import main
from mrest.data.store import Dataset
from mrest.runtime.stepper import PolicyStepper

torch.set_num_threads(1)


def test_the_stepper_steps_through_a_chunk_between_fast_ticks(tiny_chunked_run):
    ckpt, data, _ = tiny_chunked_run
    policy = load_policy(ckpt).eval()
    blend = policy.chunk_blend
    assert blend is not None and blend.horizon == 4
    ds = Dataset.open(data)
    stepper = PolicyStepper(policy, ds.streams, instruction=ds.episodes[0].instruction)
    for name in ("third_person_rgb", "wrist_rgb", "force_torque", "proprio"):
        t = ds.times(0, name)
        for i in np.flatnonzero(t <= 0.2e9):
            stepper.observe(name, int(t[i]), ds.read(0, name, [int(i)])[0])
    for stage in ("slow", "mid"):
        stepper.run_tick(stage, 0)
    stepper.run_tick("fast", 0)
    chunk = stepper.outputs["fast"].newest().value[0].numpy()                 # (4, A)
    step = blend.step_ns
    got = np.stack([stepper.action_at(j * step) for j in range(6)])
    # one chunk available: its entries in order, then its last action held
    np.testing.assert_allclose(got[:4], chunk, rtol=1e-6)
    np.testing.assert_allclose(got[4], chunk[3], rtol=1e-6)
    assert not np.allclose(got[0], got[1])  # the entries differ: it is not one action repeated


@pytest.mark.parametrize(("PRECISION", "DECAY"), [("fp32", []), ("auto", []),
                                                  ("fp32", ["--chunk-decay", "-0.2"])])
def test_run_replay_drives_a_chunking_policy(tiny_chunked_run, tmp_path, capsys, PRECISION,
                                             DECAY):
    """The blended action, not the chunk, reaches the robot (the executor refuses an action
    of another size than the policy's action stream, which would trip the run), with the
    checkpoint's blend or another one given at run time."""
    ckpt, data, clip = tiny_chunked_run
    out = tmp_path / "out"
    rc = main(["run", "--checkpoint", str(ckpt), "--robot", "replay", "--data", str(data),
               "--duration", "1.0", "--out", str(out), "--vlm-path", str(clip),
               "--stale-periods", "50", "--max-misses", "1000", "--precision", PRECISION,
               *DECAY])
    assert rc == 0, capsys.readouterr().err
    m = json.loads((out / "metrics.json").read_text())
    assert m["trip"] is None and m["stages"]["fast"]["ticks"] > 20


def test_a_precision_wrapper_keeps_the_chunk_blending(tiny_chunked_run):
    from mrest.runtime.precision import PrecisionConfig, PrecisionPolicy

    ckpt, _, _ = tiny_chunked_run
    policy = load_policy(ckpt).eval()
    wrapped = PrecisionPolicy(policy, PrecisionConfig(precision="fp32"))
    assert wrapped.chunk_blend == policy.chunk_blend is not None

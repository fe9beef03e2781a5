"""Data-parallel training: ``torchrun -m mrest train`` on 2 gloo processes trains what one
process trains with the same (combined) global batch, and only rank 0 writes.

Tolerance of the 2-process test, after 6 AdamW steps at peak lr 1e-3 (cpu preset at tiny sizes;
float32: gloo's allreduce sums the two parts' gradients in another order than one process's
backward does; measured on a 2-core x86-64 CPU):

* the parameters' distance from the one-process run is below 1e-3 of the distance the
  one-process run moved them from their initial values (measured 6.3e-5; fused against
  foreach AdamW in one process, a last-bit change alone, gives 2.4e-5; DDP's plain mean of the
  two parts' losses, without the label weighting, gives 0.24);
* no parameter differs by more than 2e-4 (measured 3.9e-5, on the target token's score bias
  and attention key biases: their gradient is 0 in exact arithmetic, softmax being
  shift-invariant, and AdamW turns the rounding noise into steps of a few % of lr; foreach
  AdamW alone: 1.1e-5; the unweighted mean: 4.2e-3);
* the per-epoch mean losses agree to 1e-6 relative.

Dropout, wrist augmentation and third-person crop draws are off here: their random draws are
per rank (``DistContext.seed_epoch``), so with them on the runs agree in distribution only.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from mrest.checkpoints.store import read_document
from mrest.configs import apply_overrides, preset
from mrest.train.data import TrainData
from mrest.train.distributed import loss_scales, share_bounds, split_batch
from mrest.train.loop import setup, train

SETS = ["vlm.backend=hf-clip", "train.epochs=2", "train.steps_per_epoch=3",
        "train.batch_size=16", "train.num_threads=1", "policy.wrist_image_size=32",
        "policy.wrist_widths=8,16", "policy.wrist_blocks=1,1", "policy.dropout=0",
        "augment.enabled=false", "augment.third_person_offsets=1", "train.keypoint_scenes=0"]
REL_TOL, ABS_TOL, LOSS_RTOL = 1e-3, 2e-4, 1e-6

WORKER = """
import json, sys
from mrest.configs import apply_overrides, preset
from mrest.train.loop import train
data, out, stop, sets = sys.argv[1], sys.argv[2], int(sys.argv[3]), json.loads(sys.argv[4])
train(apply_overrides(preset("cpu"), sets), data, out, quiet=True,
      stop_after_epoch=stop or None)
"""


def _cfg(clip_dir):
    return apply_overrides(preset("cpu"), [*SETS, f"vlm.path={clip_dir}"])


def _torchrun(args: list[str], nproc: int = 2) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone",
           "--nproc_per_node", str(nproc), *args]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    return res


def _cli_args(dataset, clip_dir, out) -> list[str]:
    args = ["-m", "mrest", "train", "--data", str(dataset), "--preset", "cpu", "--out",
            str(out), "--vlm-path", str(clip_dir)]
    for s in SETS:
        args += ["--set", s]
    return args


def _weights(run: Path) -> dict[str, torch.Tensor]:
    w = load_file(str(run / "checkpoint" / "policy.safetensors"))
    return {k: v for k, v in w.items() if v.is_floating_point()}


def _flat(w: dict[str, torch.Tensor], keys) -> torch.Tensor:
    return torch.cat([w[k].flatten().double() for k in keys])


def _history(run: Path) -> list[float]:
    return [h["loss"] for h in read_document(run / "checkpoint")["progress"]["history"]]


@pytest.fixture(scope="module")
def two_process_run(tmp_path_factory, dataset, clip_dir):
    out = tmp_path_factory.mktemp("dist") / "run2"
    res = _torchrun(_cli_args(dataset, clip_dir, out))
    return out, res.stdout


@pytest.mark.slow
def test_two_gloo_processes_train_like_one_process_with_the_combined_batch(
        tmp_path, dataset, clip_dir, two_process_run):
    run2, stdout = two_process_run
    cfg = _cfg(clip_dir)
    one = train(cfg, dataset, tmp_path / "run1", quiet=True)
    w0 = {k: v for k, v in setup(cfg, dataset)[1].checkpoint_state().items()
          if v.is_floating_point()}
    w1, w2 = _weights(tmp_path / "run1"), _weights(run2)
    assert w1.keys() == w2.keys() and set(w1) <= set(w0)
    keys = sorted(w1)
    moved = (_flat(w1, keys) - _flat(w0, keys)).norm()
    diff = _flat(w2, keys) - _flat(w1, keys)
    assert moved > 0.1  # the runs trained
    assert diff.norm() / moved < REL_TOL, float(diff.norm() / moved)
    assert diff.abs().max() < ABS_TOL, float(diff.abs().max())
    assert read_document(run2 / "checkpoint")["progress"]["step"] == one.steps == 6
    assert _history(run2) == pytest.approx(_history(tmp_path / "run1"), rel=LOSS_RTOL)

    # rank 0 alone wrote and reported: one summary, one log, one TensorBoard file
    summaries = [json.loads(line) for line in stdout.splitlines() if line.startswith("{")]
    assert len(summaries) == 1 and summaries[0]["steps"] == 6
    assert stdout.count("stage chain:") == 1
    assert stdout.count("2 processes (gloo)") == 1
    assert len(list((run2 / "tb").iterdir())) == 1
    assert {p.name for p in run2.iterdir()} <= {".mrest-output", "config.json", "checkpoint",
                                                "tb", "feature_cache"}
    assert not list(run2.rglob("*.tmp"))


@pytest.mark.slow
def test_two_process_run_resumes(tmp_path, dataset, clip_dir, two_process_run):
    """Stopped after epoch 1 by 2 processes, then resumed by torchrun -m mrest train: the
    same epoch-1 state and, after epoch 2, the uninterrupted run within the tolerance above
    (not bit-exact: the frozen text encoder's memoised embeddings are computed in batches of
    whichever instructions come first, which a resume changes -- one process too)."""
    run2, _ = two_process_run
    out = tmp_path / "resumed"
    worker = tmp_path / "worker.py"
    worker.write_text(WORKER)
    sets = json.dumps([*SETS, f"vlm.path={clip_dir}"])
    _torchrun([str(worker), str(dataset), str(out), "1", sets])
    assert read_document(out / "checkpoint")["progress"]["epoch"] == 1
    res = _torchrun(_cli_args(dataset, clip_dir, out))
    assert res.stdout.count("resumed from") == 1 and "at epoch 1 (step 3)" in res.stdout
    doc = read_document(out / "checkpoint")["progress"]
    assert (doc["epoch"], doc["step"]) == (2, 6)
    assert _history(out)[0] == _history(run2)[0]
    assert _history(out) == pytest.approx(_history(run2), rel=LOSS_RTOL)
    wa, wb = _weights(run2), _weights(out)
    keys = sorted(wa)
    diff = _flat(wb, keys) - _flat(wa, keys)
    assert diff.abs().max() < ABS_TOL, float(diff.abs().max())


# ---------------------------------------------------------------------------- the batch rule

def test_global_batches_split_into_contiguous_disjoint_parts_at_group_boundaries():
    rng = np.random.default_rng(0)
    for _ in range(300):
        sizes = rng.integers(1, 6, size=rng.integers(1, 12))
        group_of = np.repeat(np.arange(len(sizes)), sizes)
        batch = list(rng.permutation(1000)[:len(group_of)])  # any item ids
        lookup = np.full(1000, -1)
        lookup[batch] = group_of
        for world in (1, 2, 3, 4, 8):
            parts = split_batch(batch, lookup, world)
            assert len(parts) == world
            assert [i for p in parts for i in p] == batch  # contiguous, disjoint, complete
            if len(batch) >= world:
                assert all(parts)
            if len(sizes) >= world:  # enough groups: no group is cut
                for a, b in zip(parts[:-1], parts[1:], strict=True):
                    assert lookup[a[-1]] != lookup[b[0]]
    assert split_batch([7], np.zeros(8, np.int64), 3) == [[7], [], []]


def test_loss_scales_and_scene_shares():
    assert loss_scales([6, 2]) == [1.5, 0.5]
    assert loss_scales([3, 0, 1]) == [2.25, 0.0, 0.75]
    assert share_bounds([6, 2], 32) == [(0, 24), (24, 32)]
    assert share_bounds([1, 0], 5) == [(0, 5), (5, 5)]


def test_label_weighted_part_gradients_sum_to_the_global_batch_gradient(dataset, clip_dir):
    """What DDP computes from the two parts (mean of the scaled losses' gradients) is the
    gradient one process computes on the whole batch (chunks that run past an episode's end
    make the parts' label counts differ from their row counts)."""
    cfg = _cfg(clip_dir)
    _, policy, _, tdata = setup(cfg, dataset)
    policy.train()
    params = policy.trainable_parameters()
    group_of = np.full(len(tdata.sampler), -1)
    for g, members in enumerate(tdata.groups):
        group_of[members] = g
    checked_uneven = False
    for idx in tdata.epoch_batches(0, 16, True, 0, steps=6):
        batch = tdata.make_batch(idx)
        assert tdata.label_count(idx) == int(batch.action_valid.sum())
        whole = torch.autograd.grad(policy(batch)[0], params, allow_unused=True)
        parts = split_batch(idx, group_of, 2)
        counts = [tdata.label_count(p) for p in parts]
        checked_uneven |= counts[0] * len(parts[1]) != counts[1] * len(parts[0])
        summed = [torch.zeros_like(p) for p in params]
        for part, scale in zip(parts, loss_scales(counts), strict=True):
            loss = policy(tdata.make_batch(part))[0] * scale / len(parts)
            for acc, g in zip(summed, torch.autograd.grad(loss, params, allow_unused=True),
                              strict=True):
                if g is not None:
                    acc += g
        a = torch.cat([(torch.zeros_like(p) if g is None else g).flatten()
                       for g, p in zip(whole, params, strict=True)])
        b = torch.cat([s.flatten() for s in summed])
        assert (a - b).norm() <= 1e-5 * a.norm(), float((a - b).norm() / a.norm())
    assert checked_uneven


def test_one_process_without_torchrun_is_untouched_and_bad_environments_are_named(monkeypatch):
    from mrest.train.distributed import init_from_env

    for v in ("RANK", "WORLD_SIZE", "LOCAL_RANK"):
        monkeypatch.delenv(v, raising=False)
    ctx = init_from_env("cpu")
    assert (ctx.world, ctx.rank, ctx.active, ctx.backend) == (1, 0, False, None)
    monkeypatch.setenv("WORLD_SIZE", "1")
    monkeypatch.setenv("RANK", "0")
    assert not init_from_env("cpu").active
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.setenv("RANK", "2")
    from mrest.errors import ConfigError

    with pytest.raises(ConfigError, match="RANK=2"):
        init_from_env("cpu")
    monkeypatch.setenv("RANK", "1")
    monkeypatch.delenv("MASTER_ADDR", raising=False)
    with pytest.raises(ConfigError, match="MASTER_ADDR.*torchrun"):
        init_from_env("cpu")


def test_train_data_of_test_dataset(dataset):  # label_count on single-step labels: one each
    from mrest.data.store import Dataset
    from mrest.data.synthetic import synthetic_stages

    td = TrainData(Dataset.open(dataset), synthetic_stages())
    idx = td.epoch_batches(0, 8, True, 0, steps=1)[0]
    assert td.label_count(idx) == len(idx)

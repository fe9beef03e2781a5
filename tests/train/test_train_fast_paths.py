"""The training speed-ups change how a step runs, not what it computes."""

from __future__ import annotations

import numpy as np
import torch

from mrest.data.store import Dataset
from mrest.data.synthetic import synthetic_stages
from mrest.train.data import TrainData
from mrest.train.optim import make_optimizer
from mrest.train.ram_streams import RamStream


def _stage_tensors(si) -> dict[str, torch.Tensor]:
    return {**{f"s/{k}": v for k, v in si.streams.items()},
            **{f"m/{k}": v for k, v in si.stream_missing.items()},
            **{f"u/{k}": v for k, v in si.upstream_missing.items()}}


def test_images_in_ram_give_the_same_batches(dataset):
    ds = Dataset.open(dataset)
    plain, held = TrainData(ds, synthetic_stages()), TrainData(ds, synthetic_stages())
    streams = ["wrist_rgb", "third_person_rgb"]
    assert not held.preload_images(streams, max_bytes=1000)  # over the cap: nothing held
    assert not held._ram
    assert held.preload_images(streams, max_bytes=2**30)
    for grouped in (True, False):
        for idx in plain.epoch_batches(0, 16, grouped, 0, steps=4):
            a = plain.make_batch(idx, dedupe=grouped)
            b = held.make_batch(idx, dedupe=grouped)
            assert a.inputs.keys() == b.inputs.keys()
            for sa, sb in ((a.inputs[n], b.inputs[n]) for n in a.inputs):
                ta, tb = _stage_tensors(sa), _stage_tensors(sb)
                assert ta.keys() == tb.keys()
                assert all(torch.equal(ta[k], tb[k]) for k in ta)
            assert torch.equal(a.action, b.action)
            assert all(torch.equal(a.rows[n], b.rows[n]) for n in a.rows)


def _params() -> list[torch.nn.Parameter]:
    g = torch.Generator().manual_seed(0)
    return [torch.nn.Parameter(torch.randn(s, generator=g)) for s in ((8, 5), (5,), (3, 2, 2))]


def _run(fused: bool, steps: int = 5) -> tuple[torch.optim.AdamW, list[torch.nn.Parameter]]:
    ps = _params()
    opt = make_optimizer(ps, 1e-2, 0.01, fused=fused)
    g = torch.Generator().manual_seed(1)
    for _ in range(steps):
        for p in ps:
            p.grad = torch.randn(p.shape, generator=g)
        opt.step()
    return opt, ps


def test_fused_adamw_is_the_same_update():
    fused_opt, fused = _run(True)
    ref_opt, ref = _run(False)
    assert fused_opt.defaults["fused"] and not ref_opt.defaults["fused"]
    for a, b in zip(fused, ref, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-6, atol=1e-6)
    # a resume state written by either kernel loads into the other
    ps = _params()
    make_optimizer(ps, 1e-2, 0.01, fused=True).load_state_dict(ref_opt.state_dict())


def test_ram_stream_take_matches_per_episode_reads():
    rng = np.random.default_rng(0)
    parts = [rng.normal(size=(n, 2, 3)).astype(np.float32) for n in (5, 1, 7)]
    eps = [4, 0, 9]
    ram = RamStream(eps, parts)
    assert np.array_equal(ram.episode(9), parts[2])
    which = np.array([2, 0, 1, 2, 0])
    idx = np.array([[-1, 6], [0, 4], [-1, 0], [3, -1], [-1, -1]])
    got = ram.take(np.array(eps)[which], idx)
    for b, (k, row) in enumerate(zip(which, idx, strict=True)):
        for w, i in enumerate(row):
            want = np.zeros((2, 3), np.float32) if i < 0 else parts[k][i]
            assert np.array_equal(got[b, w], want)
    assert not ram.take(np.array([4]), np.array([[-1]])).any()


def test_the_automatic_image_cap_is_a_third_of_available_memory(monkeypatch):
    from mrest.configs import apply_overrides, preset
    from mrest.train import loop

    class Held:
        def __init__(self):
            self.caps = []

        def preload_images(self, streams, cap):
            self.caps.append(cap)
            return True

    monkeypatch.setattr(loop, "available_memory_bytes", lambda: 9 * 2**30)
    monkeypatch.setattr(loop, "image_streams", lambda policy, cache: ["wrist_rgb"])
    for sets, want in (([], 3 * 2**30), (["train.preload_images_mib=100"], 100 * 2**20),
                       (["train.preload_images_mib=0"], None)):
        held = Held()
        loop.preload_images(apply_overrides(preset("cpu"), sets), None, held, None)
        assert held.caps == ([] if want is None else [want])
    assert loop.available_memory_bytes() > 0

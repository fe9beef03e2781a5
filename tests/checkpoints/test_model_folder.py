"""Model folders (issue 17, item 3): `mrest export-model` / save_pretrained write config.json +
model.safetensors + a README.md model card; from_pretrained reads them back through the
checkpoint's own no-pickle, hash-checked path and gives the same actions bit for bit; the card
states the suite, streams, stage chain, training data size and the evaluations it was given,
with their Wilson intervals."""

from __future__ import annotations

import json
import pickle
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

_TESTS = Path(__file__).resolve().parents[1]
for _p in (_TESTS / "eval", _TESTS / "runtime"):
    if str(_p) not in sys.path:
        sys.path.insert(0, str(_p))

import reach_env  # noqa: E402,F401  (registers the "synthetic" suite the tiny run evaluates on)

from mrest.checkpoints import from_pretrained, save_pretrained  # noqa: E402
from mrest.checkpoints.format import (  # noqa: E402
    MODEL_JSON,
    MODEL_WEIGHTS,
    POLICY_WEIGHTS,
    CheckpointError,
    find_checkpoint,
)
from mrest.checkpoints.store import load_policy  # noqa: E402
from mrest.cli import main  # noqa: E402
from mrest.data.store import Dataset  # noqa: E402
from mrest.outputs import MARKER  # noqa: E402
from mrest.runtime.stepper import VirtualClockRunner  # noqa: E402
from mrest.schedule import tick_times_ns  # noqa: E402


@pytest.fixture(autouse=True)
def _one_thread():
    torch.set_num_threads(1)


@pytest.fixture(scope="module")
def evals(tiny_trained_run, tmp_path_factory):
    """Two real evaluations of the tiny checkpoint: train split on validation seeds, and
    held-out-visual on test seeds (2 episodes per task each)."""
    from mrest.eval.evaluate import evaluate

    ckpt, _, _ = tiny_trained_run
    root = tmp_path_factory.mktemp("model_evals")
    evaluate(ckpt, "synthetic", split="train", episodes_per_task=2, out_dir=root / "ev-train",
             progress=False)
    evaluate(ckpt, "synthetic", split="heldout-visual", episodes_per_task=2,
             out_dir=root / "ev-hv", progress=False, seed_set="test")
    return root / "ev-train", root / "ev-hv"


@pytest.fixture(scope="module")
def exported(tiny_trained_run, evals, tmp_path_factory):
    """A model folder written by `mrest export-model` from the tiny run directory."""
    ckpt, _, _ = tiny_trained_run
    folder = tmp_path_factory.mktemp("model_export") / "tiny-policy"
    rc = main(["export-model", "--checkpoint", str(ckpt.parent), "--eval", str(evals[0]),
               str(evals[1] / "eval.json"), "--out", str(folder), "--license", "mit"])
    assert rc == 0
    return folder


def replay_actions(policy, data: Path, episode: int = 0) -> np.ndarray:
    """Every recorded sample of one episode fed at its capture time; the action at every
    control tick (virtual clock: the same per-tick code as evaluation and the runtime)."""
    ds = Dataset.open(data)
    runner = VirtualClockRunner(policy, ds.streams, instruction=ds.episodes[episode].instruction)
    streams = {s for st in runner.stages for s in st.streams}
    events = sorted((int(t), s, i) for s in streams for i, t in enumerate(ds.times(episode, s)))
    samples = {s: ds.read(episode, s) for s in streams}
    actions, e = [], 0
    for t in tick_times_ns(runner.stages[-1].rate_hz, ds.episodes[episode].t_end_ns):
        while e < len(events) and events[e][0] <= t:
            _, s, i = events[e]
            runner.observe(s, events[e][0], samples[s][i])
            e += 1
        a = runner.step_until(int(t))
        if a is not None:
            actions.append(np.asarray(a, np.float32))
    assert actions
    return np.stack(actions)


def test_the_folder_holds_config_weights_card_and_results(exported, tiny_trained_run):
    ckpt, _, _ = tiny_trained_run
    names = {p.name for p in exported.iterdir()}
    assert names == {MODEL_JSON, MODEL_WEIGHTS, "README.md", "eval_results.json", MARKER}
    assert not any(n.endswith((".pt", ".pkl", ".bin")) for n in names)  # nothing pickled
    assert (exported / MODEL_WEIGHTS).read_bytes() == (ckpt / POLICY_WEIGHTS).read_bytes()
    doc = json.loads((exported / MODEL_JSON).read_text())
    assert doc["format"] == "mrest-policy" and doc["weights"]["file"] == MODEL_WEIGHTS
    assert doc["weights"]["bytes"] == (exported / MODEL_WEIGHTS).stat().st_size
    assert doc["export"]["source"] == str(ckpt)
    assert find_checkpoint(exported) == exported
    assert find_checkpoint(exported / MODEL_JSON) == exported
    # a run directory's training config.json is not mistaken for a model folder
    assert find_checkpoint(ckpt.parent) == ckpt


def test_from_pretrained_gives_the_same_actions_bit_for_bit(exported, tiny_trained_run,
                                                            monkeypatch):
    ckpt, data, _ = tiny_trained_run
    original = load_policy(ckpt)

    def no_unpickling(*a, **k):
        raise AssertionError("loading a model folder unpickled something")

    monkeypatch.setattr(torch, "load", no_unpickling)
    monkeypatch.setattr(pickle, "load", no_unpickling)
    monkeypatch.setattr(pickle, "loads", no_unpickling)
    loaded = from_pretrained(exported)
    monkeypatch.undo()
    a, b = original.state_dict(), loaded.state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert loaded.stages == original.stages and loaded.streams == original.streams
    torch.manual_seed(0)
    want = replay_actions(original, data)
    torch.manual_seed(0)
    got = replay_actions(loaded, data)
    assert want.shape == got.shape and np.array_equal(want, got)


def test_save_pretrained_from_a_loaded_policy_round_trips(tiny_trained_run, exported, tmp_path):
    ckpt, data, _ = tiny_trained_run
    policy = from_pretrained(exported)
    folder = save_pretrained(policy, tmp_path / "again")
    assert (folder / MODEL_WEIGHTS).is_file()
    again = from_pretrained(folder)
    assert np.array_equal(replay_actions(policy, data), replay_actions(again, data))
    # the record of the training data travels with the folder
    first = json.loads((exported / MODEL_JSON).read_text())["training_data"]
    assert json.loads((folder / MODEL_JSON).read_text())["training_data"] == first


def _front_matter(card: str) -> dict:
    assert card.startswith("---\n")
    return yaml.safe_load(card.split("---\n")[1])


def _rate(successes: int, n: int, interval: list[float]) -> str:
    return (f"{100 * successes / n:.1f} % [{100 * interval[0]:.1f}, {100 * interval[1]:.1f}] "
            f"({successes}/{n})")


def test_the_card_states_suite_streams_chain_data_and_results(exported, evals,
                                                              tiny_trained_run):
    from mrest.train.data import TrainData

    ckpt, data, _ = tiny_trained_run
    card = (exported / "README.md").read_text()
    meta = _front_matter(card)
    assert meta["library_name"] == "mrest" and meta["license"] == "mit"
    assert {"mrest", "robotics", "suite-synthetic"} <= set(meta["tags"])
    assert meta["datasets"] == [data.name]
    doc = json.loads((exported / MODEL_JSON).read_text())
    assert "## Suite" in card and "`synthetic`" in card
    for s in doc["streams"]:  # every stream with its shape and rate
        shape = "x".join(str(d) for d in s["shape"])
        assert f"| `{s['name']}` | {s['kind']} | {shape} | {s['dtype']} | {s['rate_hz']:g} |" \
            in card
    for st in doc["stages"]:  # the stage chain with its rates
        assert f"| {st['name']} | {st['rate_hz']:g} | " in card
    # training data size: episodes and control ticks, as training counted them
    ds = Dataset.open(data)
    tdata = TrainData(ds, load_policy(ckpt).stages, split="train")
    record = doc["training_data"]
    assert record["episodes"] == len(tdata.episodes) == 3
    assert record["control_ticks"] == tdata.num_items > 0
    assert f"**{len(tdata.episodes)} episodes**" in card
    assert f"**{tdata.num_items} control ticks**" in card
    # every evaluation, overall and per task, with the Wilson interval eval.json recorded
    index = {r["dataset"]["split"]: r for r in meta["model-index"][0]["results"]}
    results = json.loads((exported / "eval_results.json").read_text())["results"]
    assert len(results) == 2
    for ev in evals:
        d = json.loads((ev / "eval.json").read_text())
        assert _rate(d["successes"], d["episodes_total"], d["success_interval95"]) in card
        assert f"### synthetic / {d['split']} split, {d['seed_set']} seeds" in card
        section = card.split(f"### synthetic / {d['split']} split")[1].split("###")[0]
        for task, t in d["per_task"].items():
            assert f"| `{task}` | {_rate(t['successes'], t['episodes'], t['interval95'])} |" \
                in section
        assert index[d["split"]]["metrics"][0]["value"] == round(100 * d["success_mean"], 1)
        lo, hi = d["success_interval95"]
        assert f"[{100 * lo:.1f}, {100 * hi:.1f}]" in index[d["split"]]["metrics"][0]["name"]
    # the VLM and how to get it, and how to load the folder
    assert doc["vlm"]["identity"]["weights_sha256"] in card
    assert "hf download openai/clip-vit-base-patch32" in card
    assert "from_pretrained(" in card and "mrest eval --checkpoint FOLDER" in card


def test_a_folder_without_evaluations_says_so(tiny_trained_run, tmp_path):
    ckpt, _, _ = tiny_trained_run
    folder = save_pretrained(ckpt, tmp_path / "m")
    card = (folder / "README.md").read_text()
    assert "No evaluation results were attached" in card and "model-index" not in card
    assert json.loads((folder / "eval_results.json").read_text())["results"] == []


def test_evaluating_the_folder_is_evaluating_the_checkpoint(exported, tmp_path, capsys):
    rc = main(["eval", "--checkpoint", str(exported), "--suite", "synthetic",
               "--episodes-per-task", "1", "--out", str(tmp_path / "ev"), "--no-progress"])
    assert rc == 0
    d = json.loads((tmp_path / "ev" / "eval.json").read_text())
    assert d["checkpoint"]["weights_sha256"] == \
        json.loads((exported / MODEL_JSON).read_text())["weights"]["sha256"]
    # ... so that evaluation may go into a re-export of the folder
    folder = save_pretrained(exported, tmp_path / "re", evals=[tmp_path / "ev"])
    assert "synthetic / train split, validation seeds" in (folder / "README.md").read_text()


def test_export_refuses_evaluations_of_other_weights(tiny_trained_run, evals, tmp_path,
                                                     capsys):
    ckpt, _, _ = tiny_trained_run
    other = tmp_path / "other-eval"
    shutil.copytree(evals[0], other)
    d = json.loads((other / "eval.json").read_text())
    d["checkpoint"]["weights_sha256"] = "0" * 64
    (other / "eval.json").write_text(json.dumps(d))
    rc = main(["export-model", "--checkpoint", str(ckpt), "--eval", str(other), "--out",
               str(tmp_path / "m")])
    err = capsys.readouterr().err
    assert rc == 2 and "evaluated other weights" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "m").exists() and not (tmp_path / "m.tmp").exists()
    (other / "eval.json").write_text("{}")
    with pytest.raises(CheckpointError, match="not an mrest eval.json"):
        save_pretrained(ckpt, tmp_path / "m", evals=[other])


def test_export_writes_only_new_folders_or_its_own(tiny_trained_run, tmp_path, capsys):
    ckpt, _, _ = tiny_trained_run
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    assert main(["export-model", "--checkpoint", str(ckpt), "--out", str(mine)]) == 2
    assert main(["export-model", "--checkpoint", str(ckpt), "--out", str(mine),
                 "--force"]) == 2
    assert (mine / "notes.txt").read_text() == "keep me"
    folder = tmp_path / "model"
    assert main(["export-model", "--checkpoint", str(ckpt), "--out", str(folder)]) == 0
    assert main(["export-model", "--checkpoint", str(ckpt), "--out", str(folder)]) == 2
    assert "--force" in capsys.readouterr().err
    assert main(["export-model", "--checkpoint", str(ckpt), "--out", str(folder), "--name",
                 "renamed", "--force"]) == 0
    assert (folder / "README.md").read_text().count("# renamed") == 1


def test_export_needs_the_training_data_to_state_its_size(tiny_trained_run, tmp_path, capsys):
    ckpt, data, _ = tiny_trained_run
    moved = tmp_path / "ck"
    shutil.copytree(ckpt, moved)
    doc = json.loads((moved / "policy.json").read_text())
    doc["progress"]["dataset"] = str(tmp_path / "gone")
    (moved / "policy.json").write_text(json.dumps(doc))
    rc = main(["export-model", "--checkpoint", str(moved), "--out", str(tmp_path / "m")])
    err = capsys.readouterr().err
    assert rc == 2 and "--data" in err and str(tmp_path / "gone") in err
    assert main(["export-model", "--checkpoint", str(moved), "--out", str(tmp_path / "m"),
                 "--data", str(data)]) == 0


def test_tampered_weights_are_refused(exported, tmp_path):
    folder = tmp_path / "f"
    shutil.copytree(exported, folder)
    w = folder / MODEL_WEIGHTS
    raw = bytearray(w.read_bytes())
    raw[-8:] = b"\x7f" * 8
    w.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="SHA-256") as e:
        from_pretrained(folder)
    assert str(w) in str(e.value) and MODEL_JSON in str(e.value)


def test_from_pretrained_reads_local_folders_only(tmp_path, monkeypatch):
    import huggingface_hub

    def no_network(*a, **k):
        raise AssertionError("from_pretrained tried to download")

    for fn in ("hf_hub_download", "snapshot_download"):
        monkeypatch.setattr(huggingface_hub, fn, no_network)
    with pytest.raises(CheckpointError, match="never downloads"):
        from_pretrained("someone/some-policy")
    with pytest.raises(CheckpointError, match="no mrest checkpoint"):
        from_pretrained(tmp_path)


def test_a_folder_on_a_machine_without_the_recorded_vlm_dir(exported, tiny_trained_run,
                                                          tmp_path):
    _, _, clip = tiny_trained_run
    folder = tmp_path / "elsewhere"
    shutil.copytree(exported, folder)
    doc = json.loads((folder / MODEL_JSON).read_text())
    gone = str(tmp_path / "no-clip-here")
    doc["vlm"]["kwargs"]["path"] = doc["vlm"]["resolved_path"] = gone
    (folder / MODEL_JSON).write_text(json.dumps(doc))
    with pytest.raises(CheckpointError, match="vlm_path"):
        from_pretrained(folder)
    copy = tmp_path / "my-clip"
    shutil.copytree(clip, copy)
    assert from_pretrained(folder, vlm_path=copy).stages

"""Checkpoint weights carry their SHA-256: a flipped bit or a truncated file is refused with a
message naming the file, by the loader and by `mrest eval` / `mrest run`; old checkpoints
without a recorded hash still load."""

from __future__ import annotations

import json
import shutil
import struct

import pytest

from mrest.checkpoints.store import POLICY_JSON, POLICY_WEIGHTS, CheckpointError, load_policy
from mrest.cli import main


@pytest.fixture
def ckpt_copy(tiny_trained_run, tmp_path):
    ckpt, data, clip = tiny_trained_run
    dst = tmp_path / "checkpoint"
    shutil.copytree(ckpt, dst)
    return dst, data, clip


def tensor_offset(path, name: str) -> int:
    """Byte offset of tensor ``name``'s data in a safetensors file."""
    raw = path.read_bytes()
    (n,) = struct.unpack("<Q", raw[:8])
    header = json.loads(raw[8:8 + n])
    return 8 + n + header[name]["data_offsets"][0]


def test_checkpoint_records_the_weights_hash(ckpt_copy):
    ckpt, _, _ = ckpt_copy
    doc = json.loads((ckpt / POLICY_JSON).read_text())
    assert doc["weights"]["file"] == POLICY_WEIGHTS and len(doc["weights"]["sha256"]) == 64
    assert doc["weights"]["bytes"] == (ckpt / POLICY_WEIGHTS).stat().st_size


def test_flipped_bits_are_refused_naming_the_file(ckpt_copy, tmp_path, capsys):
    ckpt, _, clip = ckpt_copy
    w = ckpt / POLICY_WEIGHTS
    raw = bytearray(w.read_bytes())
    at = tensor_offset(w, "head.mlp.0.bias")
    raw[at:at + 64] = b"\xff" * 64  # the probe: NaNs in the head's bias
    w.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="SHA-256") as e:
        load_policy(ckpt, vlm_path=str(clip))
    assert str(w) in str(e.value)
    rc = main(["eval", "--checkpoint", str(ckpt), "--suite", "coarse", "--episodes-per-task",
               "1", "--out", str(tmp_path / "ev"), "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and "SHA-256" in err and str(w) in err and len(err.strip().splitlines()) == 1


def test_truncated_weights_are_refused_naming_the_file(ckpt_copy, tmp_path, capsys):
    ckpt, data, clip = ckpt_copy
    w = ckpt / POLICY_WEIGHTS
    w.write_bytes(w.read_bytes()[: w.stat().st_size // 2])
    with pytest.raises(CheckpointError, match="truncated"):
        load_policy(ckpt, vlm_path=str(clip))
    rc = main(["run", "--checkpoint", str(ckpt), "--robot", "replay", "--data", str(data),
               "--duration", "1", "--out", str(tmp_path / "run"), "--vlm-path", str(clip)])
    err = capsys.readouterr().err
    assert rc == 2 and "truncated" in err and str(w) in err
    assert not (tmp_path / "run").exists()  # refused before anything was written


def test_checkpoints_without_a_recorded_hash_still_load(ckpt_copy):
    ckpt, _, clip = ckpt_copy
    doc = json.loads((ckpt / POLICY_JSON).read_text())
    del doc["weights"]
    (ckpt / POLICY_JSON).write_text(json.dumps(doc))
    assert load_policy(ckpt, vlm_path=str(clip)).stages
    # ... and an unverifiable broken file still gives a message, not a SafetensorError
    (ckpt / POLICY_WEIGHTS).write_bytes(b"\x00" * 16)
    with pytest.raises(CheckpointError, match="unreadable"):
        load_policy(ckpt, vlm_path=str(clip))

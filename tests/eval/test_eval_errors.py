"""Bad input gets a clear error of the layer that found it (a suite, checkpoint or setting
error; exit code 2 from the CLI) naming what is wrong."""

from __future__ import annotations

import json
import shutil

import pytest
from reach_env import SUITE
from staged_convnet import StagedConvNet, coarse_like_streams, default_stages

from mrest.checkpoints.format import CheckpointError
from mrest.cli import main
from mrest.errors import ConfigError
from mrest.eval.errors import SuiteError
from mrest.eval.evaluate import evaluate
from mrest.eval.latency import resolve_latency
from mrest.streams import StageSpec, StreamKind, StreamSpec


def _eval(source, suite=SUITE, split="train", **kw):
    return evaluate(source, suite, split, episodes_per_task=1, progress=False, **kw)


def small_image_policy():
    return StagedConvNet(streams=coarse_like_streams(16))


def depth_policy():
    streams = {**coarse_like_streams(), "depth": StreamSpec("depth", StreamKind.RGB,
                                                            (32, 32, 3), "uint8", 30.0)}
    stages = (StageSpec("slow", 5.0, ("depth",)),) + default_stages()[1:]
    return StagedConvNet(streams=streams, stages=stages)


def test_unknown_suite_and_split():
    with pytest.raises(SuiteError, match="unknown suite 'nope'.*reach-test"):
        _eval(small_image_policy, suite="nope")
    with pytest.raises(SuiteError, match="unknown split 'test'.*heldout-visual"):
        _eval(small_image_policy, split="test")


def test_streams_with_other_shapes_or_missing_are_refused():
    with pytest.raises(SuiteError, match=r"third_person_rgb.*\[16, 16, 3\].*\[32, 32, 3\]"):
        _eval(small_image_policy)
    with pytest.raises(SuiteError, match="'depth' is not provided by the suite"):
        _eval(depth_policy)


def test_missing_checkpoint_file(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist"):
        _eval(str(tmp_path / "nowhere"))
    (tmp_path / "empty").mkdir()
    with pytest.raises(CheckpointError, match="no mrest checkpoint"):
        _eval(str(tmp_path / "empty"))


def test_checkpoint_of_another_suite(synthetic_checkpoint):
    with pytest.raises(SuiteError, match="trained on suite 'synthetic', not 'reach-test'"):
        _eval(str(synthetic_checkpoint))


def test_checkpoint_whose_streams_the_suite_lacks(synthetic_checkpoint, tmp_path):
    ck = tmp_path / "ck"
    shutil.copytree(synthetic_checkpoint, ck)
    doc = json.loads((ck / "policy.json").read_text())
    doc["suite"]["name"] = SUITE  # claims the suite, but was trained on proprio (8,)
    (ck / "policy.json").write_text(json.dumps(doc))
    with pytest.raises(SuiteError, match=r"proprio.*\[8\].*\[4\]"):
        _eval(str(ck))


def test_latency_inputs():
    with pytest.raises(ConfigError, match="STAGE=MILLISECONDS"):
        resolve_latency(["slow:120"])
    with pytest.raises(ConfigError, match="unknown stages \\['vlm'\\]"):
        _eval(lambda: StagedConvNet(), latency=resolve_latency(["vlm=5"]))
    with pytest.raises(ConfigError, match="does not exist"):
        resolve_latency(profile="/nonexistent/metrics.json")


def test_cli_prints_the_error_and_exits_2(tmp_path, capsys):
    rc = main(["eval", "--checkpoint", str(tmp_path / "nope"), "--suite", "coarse",
               "--out", str(tmp_path / "o"), "--no-progress"])
    assert rc == 2
    err = capsys.readouterr().err
    assert "mrest eval: error:" in err and "does not exist" in err
    rc = main(["report", str(tmp_path), "--out", str(tmp_path / "r")])
    assert rc == 2 and "no eval.json found" in capsys.readouterr().err

"""`mrest push-model` refuses cleanly, without touching the network: without huggingface_hub,
without a token, with a bad repository id, or on a folder that is not a model folder.
(Publishing itself is never exercised in tests.)"""

from __future__ import annotations

import sys
import types

import pytest

from mrest.checkpoints import save_pretrained
from mrest.checkpoints.hub import HubError, check_repo_id, push_to_hub
from mrest.cli import main


class _NoNetworkApi:
    def __init__(self, *a, **k):
        raise AssertionError("push-model reached the Hub client")


@pytest.fixture(scope="module")
def folder(tiny_trained_run, tmp_path_factory):
    ckpt, _, _ = tiny_trained_run
    return save_pretrained(ckpt, tmp_path_factory.mktemp("push") / "model")


def _fake_hub(monkeypatch, token):
    fake = types.ModuleType("huggingface_hub")
    fake.get_token = lambda: token
    fake.HfApi = _NoNetworkApi
    monkeypatch.setitem(sys.modules, "huggingface_hub", fake)


def test_without_huggingface_hub(folder, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "huggingface_hub", None)  # import fails
    rc = main(["push-model", str(folder), "--repo-id", "someone/tiny"])
    err = capsys.readouterr().err
    assert rc == 2 and "pip install 'mrest[hub]'" in err and len(err.strip().splitlines()) == 1


def test_without_a_token(folder, monkeypatch, capsys):
    _fake_hub(monkeypatch, token=None)
    monkeypatch.delenv("HF_TOKEN", raising=False)
    rc = main(["push-model", str(folder), "--repo-id", "someone/tiny"])
    err = capsys.readouterr().err
    assert rc == 2 and "hf auth login" in err and "HF_TOKEN" in err


def test_checks_come_before_the_hub(folder, tmp_path, monkeypatch):
    _fake_hub(monkeypatch, token="hf_not_a_real_token")
    with pytest.raises(HubError, match="not a model folder"):
        push_to_hub(tmp_path, "someone/tiny")
    with pytest.raises(HubError, match="repository id"):
        push_to_hub(folder, "not a repo id")
    for bad in ("a/b/c", "../x", "x.git", ""):
        with pytest.raises(HubError):
            check_repo_id(bad)
    assert check_repo_id("someone/tiny-policy_v1.0") == "someone/tiny-policy_v1.0"

"""Publishing a model folder to the Hugging Face Hub: only ``mrest push-model`` calls this.

Nothing else in mrest touches the network. :func:`push_to_hub` checks the folder first (a
model folder whose weights match their recorded SHA-256, with its card), then needs the
optional ``huggingface_hub`` package (``pip install 'mrest[hub]'``; transformers already
brings it) and a token (``token=``, ``HF_TOKEN`` or a saved ``hf auth login``; looking
it up reads the environment and a local file only), and only then creates the repository (if
missing) and uploads the folder, without mrest's output marker. Every refusal is a
:class:`HubError` naming what to do.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

from mrest.checkpoints.format import MODEL_CARD, CheckpointError, is_model_folder
from mrest.checkpoints.identity import checkpoint_identity
from mrest.outputs import MARKER

__all__ = ["HubError", "check_repo_id", "push_to_hub"]

_REPO_ID = re.compile(r"^([A-Za-z0-9][A-Za-z0-9._-]{0,95}/)?[A-Za-z0-9][A-Za-z0-9._-]{0,95}$")


class HubError(CheckpointError):
    """A model folder cannot be published: not a model folder, no huggingface_hub, no token,
    a bad repository id, or the Hub refused (the message says which and what to do)."""


def check_repo_id(repo_id: str) -> str:
    """``NAME`` or ``OWNER/NAME`` (letters, digits, ``.``, ``_``, ``-``)."""
    if not _REPO_ID.match(repo_id or "") or ".." in repo_id or repo_id.endswith(".git"):
        raise HubError(f"--repo-id {repo_id!r} is not a Hub repository id (OWNER/NAME)")
    return repo_id


def _hub_module() -> Any:
    try:
        import huggingface_hub
    except ImportError:
        huggingface_hub = None
    if huggingface_hub is None:
        raise HubError("publishing needs the huggingface_hub package: pip install "
                       "'mrest[hub]'")
    return huggingface_hub


def push_to_hub(folder: str | os.PathLike, repo_id: str, private: bool = False,
                token: str | None = None, commit_message: str | None = None) -> str:
    """Upload the model folder ``folder`` to the Hub model repository ``repo_id`` (created if
    missing, ``private`` then); returns the repository URL."""
    folder = Path(folder)
    if not folder.is_dir() or not is_model_folder(folder):
        raise HubError(f"{str(folder)!r} is not a model folder (write one with `mrest "
                       "export-model --checkpoint RUN --out FOLDER`)")
    if not (folder / MODEL_CARD).is_file():
        raise HubError(f"{str(folder)!r} has no {MODEL_CARD} model card; export it again with "
                       "`mrest export-model`")
    checkpoint_identity(folder)  # config.json readable, weights match their SHA-256
    check_repo_id(repo_id)
    hub = _hub_module()
    token = token or hub.get_token()
    if not token:
        raise HubError("no Hugging Face token: run `hf auth login`, set HF_TOKEN, or "
                       "pass --token")
    api = hub.HfApi(token=token)
    try:
        url = api.create_repo(repo_id, repo_type="model", private=private, exist_ok=True)
        api.upload_folder(repo_id=repo_id, repo_type="model", folder_path=str(folder),
                          commit_message=commit_message or "Upload mrest model folder",
                          ignore_patterns=[MARKER, "*.tmp"])
    except (OSError, ValueError) as e:
        raise HubError(f"the Hub refused the upload to {repo_id!r}: "
                       f"{str(e).splitlines()[0] if str(e) else type(e).__name__}") from e
    return str(url)

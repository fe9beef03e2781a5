"""The one error type of the dataset store: it always says where (episode, stream) it happened."""

from __future__ import annotations

from mrest.errors import InputError


class DatasetError(InputError):
    """A dataset is invalid, corrupted, or was used wrongly.

    The message names the dataset path, the episode and the stream whenever the problem belongs
    to one (``episode`` / ``stream`` are also kept as attributes for programs).
    """

    def __init__(self, message: str, *, path: object = None, episode: object = None,
                 stream: str | None = None):
        self.path = path
        self.episode = episode
        self.stream = stream
        where = []
        if path is not None:
            where.append(f"dataset {str(path)!r}")
        if episode is not None:
            where.append(f"episode {episode}")
        if stream is not None:
            where.append(f"stream {stream!r}")
        super().__init__(f"{', '.join(where)}: {message}" if where else message)

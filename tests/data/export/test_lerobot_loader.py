"""An mrest export opened by LeRobot's own ``LeRobotDataset`` (skipped where ``lerobot`` and
``torchcodec`` are not importable, as in CI: from PyPI, LeRobot pulls torchvision and a CUDA
PyTorch; ``docs/lerobot.md`` says how this was run here)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyarrow")
pytest.importorskip("torchcodec")
lerobot_dataset = pytest.importorskip("lerobot.datasets.lerobot_dataset")

from mrest.data.export import lerobot_format as lf  # noqa: E402
from mrest.data.export.lerobot import export_lerobot  # noqa: E402
from mrest.data.synthetic import write_synthetic_dataset  # noqa: E402


def test_lerobot_dataset_loads_an_export(tmp_path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    src = write_synthetic_dataset(tmp_path / "src", episodes=2, seconds=1.0, image_hw=(32, 32))
    out = tmp_path / "lr"
    export_lerobot(src, out, codec="h264-lossless")
    ds = lerobot_dataset.LeRobotDataset("local/mrest-export", root=out,
                                        video_backend="torchcodec")
    assert (len(ds), ds.fps, ds.num_episodes) == (152, 75, 2)
    data = pa.concat_tables([pq.read_table(p) for p in sorted(out.glob("data/*/*.parquet"))])
    for i in (0, 75, 151):
        item = ds[i]
        np.testing.assert_array_equal(item["action"].numpy(),
                                      np.asarray(data.column("action")[i].as_py(), np.float32))
        for cam in ds.meta.camera_keys:
            cur = lf.VideoCursor(out / f"videos/{cam}/chunk-000/file-000.mp4")
            ref = cur.read(i, i + 1)[0]
            cur.close()
            got = (item[cam].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
            np.testing.assert_array_equal(got, ref)
        assert item["observation.force_torque"].shape == (4, 6)
    delta = lerobot_dataset.LeRobotDataset(
        "local/mrest-export", root=out, video_backend="torchcodec",
        delta_timestamps={"action": [k / 75 for k in range(8)],
                          "observation.images.wrist_rgb": [-2 / 75, 0.0]})
    item = delta[5]
    assert item["action"].shape == (8, 7)
    assert item["observation.images.wrist_rgb"].shape == (2, 3, 32, 32)

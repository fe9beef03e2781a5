"""``mrest data import --format lerobot``: datasets mrest did not write (one written by LeRobot's
own writer, one assembled here with pyarrow), and bad input refused with one clear error."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

from mrest.cli import main  # noqa: E402
from mrest.data.errors import DatasetError  # noqa: E402
from mrest.data.export import lerobot_format as lf  # noqa: E402
from mrest.data.export.lerobot import export_lerobot  # noqa: E402
from mrest.data.export.lerobot_import import import_lerobot  # noqa: E402
from mrest.data.store import Dataset  # noqa: E402
from mrest.data.synthetic import write_synthetic_dataset  # noqa: E402
from mrest.errors import InputError  # noqa: E402
from mrest.streams import StreamKind  # noqa: E402

FIXTURE = Path(__file__).parent / "fixtures" / "lerobot_v3_so100"


def _gradient(e: int, k: int) -> np.ndarray:
    yy, xx = np.mgrid[0:48, 0:64]
    return np.stack([(xx * 3 + k * 5) % 256, (yy * 4 + e * 30) % 256,
                     np.full_like(xx, 20 * k)], -1).astype(np.uint8)


def test_imports_a_dataset_written_by_lerobot(tmp_path: Path) -> None:
    assert lf.validate_lerobot(FIXTURE)["frames"] == 19
    s = import_lerobot(FIXTURE, tmp_path / "ds")
    assert s["mode"] == "single-rate" and s["fps"] == 10
    ds = Dataset.open(tmp_path / "ds")
    assert {n: (sp.kind, sp.shape, sp.rate_hz) for n, sp in ds.streams.items()} == {
        "state": (StreamKind.PROPRIO, (6,), 10.0), "action": (StreamKind.ACTION, (6,), 10.0),
        "top": (StreamKind.RGB, (48, 64, 3), 10.0)}
    assert ds.suite["robot_type"] == "so100"
    assert [(e.instruction, e.split, e.length["top"]) for e in ds.episodes] == [
        ("task 0", "train", 12), ("task 1", "train", 7)]
    for e, n in enumerate((12, 7)):
        np.testing.assert_array_equal(ds.times(e, "action"), np.arange(n) * 100_000_000)
        k = np.arange(n, dtype=np.float32)[:, None]
        np.testing.assert_array_equal(ds.read(e, "state"), np.broadcast_to(100 * e + k, (n, 6)))
        np.testing.assert_array_equal(ds.read(e, "action"), np.arange(6) + 100 * e + k)
        frames = ds.read(e, "top").astype(float)
        ref = np.stack([_gradient(e, j) for j in range(n)]).astype(float)
        assert np.abs(frames - ref).mean() < 10  # LeRobot's AV1 at crf 30 is lossy
    assert ds.episodes[1].t_end_ns == 600_000_000


def _write_by_hand(root: Path) -> None:
    """A v3 dataset laid out unlike mrest's export: two data files, one video file per
    episode, an ``image`` feature as PNG bytes, plain (not fixed-size) lists, timestamps off the
    frame grid in episode 1, a string feature and two splits."""
    import imageio.v3 as iio

    fps = 5
    feats = {
        "observation.state": {"dtype": "float64", "shape": [3], "names": None},
        "observation.image": {"dtype": "image", "shape": [3, 8, 10],
                              "names": ["channel", "height", "width"]},
        "observation.images.cam": {"dtype": "video", "shape": [8, 10, 3],
                                   "names": ["height", "width", "channels"],
                                   "info": {"video.fps": fps}},
        "note": {"dtype": "string", "shape": [1], "names": None},
        **lf.DEFAULT_FEATURES,
    }
    info = {"codebase_version": "v3.0", "robot_type": "hand", "fps": fps,
            "total_episodes": 2, "splits": {"train": "0:1", "val": "1:2"},
            "data_path": lf.DATA_PATH, "video_path": lf.VIDEO_PATH, "features": feats}
    (root / "meta").mkdir(parents=True)
    (root / lf.INFO_PATH).write_text(json.dumps(info))
    lf.write_tasks(root / lf.TASKS_PATH, ["stack it", "open it"])
    rows, start = [], 0
    for e, n in enumerate((4, 3)):
        ts = np.arange(n) / fps + (0.013 * np.arange(n) if e == 1 else 0)
        imgs = [np.full((8, 10, 3), 10 * e + k, np.uint8) for k in range(n)]
        table = pa.table({
            "observation.state": pa.array([[float(e), float(k), 0.5] for k in range(n)]),
            "observation.image": pa.array(
                [{"bytes": iio.imwrite("<bytes>", im, extension=".png"), "path": None}
                 for im in imgs]),
            "note": pa.array([f"n{k}" for k in range(n)]),
            "timestamp": pa.array(ts.astype(np.float32)),
            "frame_index": pa.array(np.arange(n)), "episode_index": pa.array(np.full(n, e)),
            "index": pa.array(start + np.arange(n)), "task_index": pa.array(np.full(n, 1 - e)),
        })
        path = root / lf.DATA_PATH.format(chunk_index=0, file_index=e)
        path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(table, path)
        vid = lf.VideoWriter(root / lf.VIDEO_PATH.format(
            video_key="observation.images.cam", chunk_index=0, file_index=e), fps,
            "h264-lossless", 8, 10)
        vid.write(np.stack(imgs)[:, ::-1])
        vid.close()
        rows.append({"episode_index": e, "tasks": [["open it", "stack it"][e]], "length": n,
                     "data/chunk_index": 0, "data/file_index": e, "dataset_from_index": start,
                     "dataset_to_index": start + n,
                     "videos/observation.images.cam/chunk_index": 0,
                     "videos/observation.images.cam/file_index": e,
                     "videos/observation.images.cam/from_timestamp": 0.0,
                     "videos/observation.images.cam/to_timestamp": n / fps})
        start += n
    ep = root / lf.EPISODES_PATH.format(chunk_index=0, file_index=0)
    ep.parent.mkdir(parents=True)
    pq.write_table(pa.Table.from_pylist(rows), ep)


def test_imports_a_hand_made_layout(tmp_path: Path) -> None:
    _write_by_hand(tmp_path / "lr")
    import_lerobot(tmp_path / "lr", tmp_path / "ds")
    ds = Dataset.open(tmp_path / "ds")
    assert set(ds.streams) == {"state", "image", "cam"}  # the string feature is no stream
    assert ds.streams["image"].shape == (8, 10, 3) and ds.streams["state"].dtype == "float64"
    assert [(e.instruction, e.split) for e in ds.episodes] == [("open it", "train"),
                                                                ("stack it", "val")]
    np.testing.assert_array_equal(ds.times(0, "state"), [0, 200_000_000, 400_000_000,
                                                         600_000_000])
    t1 = ds.times(1, "state")  # off the grid: the recorded timestamps, to the nanosecond
    np.testing.assert_allclose(t1, (np.arange(3) / 5 + 0.013 * np.arange(3)) * 1e9, atol=100)
    np.testing.assert_array_equal(ds.read(1, "state")[:, 1], [0, 1, 2])
    assert ds.read(1, "image")[2].max() == 12 == ds.read(1, "image")[2].min()
    np.testing.assert_array_equal(ds.read(0, "cam")[3], np.full((8, 10, 3), 3, np.uint8))


def test_single_rate_reading_of_an_mrest_export(tmp_path: Path) -> None:
    src = write_synthetic_dataset(tmp_path / "src", episodes=1, seconds=0.5, image_hw=(8, 8))
    export_lerobot(src, tmp_path / "lr", codec="h264-lossless")
    s = import_lerobot(tmp_path / "lr", tmp_path / "ds", single_rate=True)
    assert s["mode"] == "single-rate"
    ds = Dataset.open(tmp_path / "ds")
    assert {sp.rate_hz for sp in ds.streams.values()} == {75.0}  # its single rate, everywhere
    assert not any(n.startswith(("t_ns", "sample_index")) for n in ds.streams)
    assert ds.streams["force_torque"].shape[1:] == (6,)  # the window, as LeRobot sees it


# ------------------------------------------------------------------------------ bad input

@pytest.fixture()
def export(tmp_path: Path) -> Path:
    src = write_synthetic_dataset(tmp_path / "src", episodes=2, seconds=0.5, image_hw=(8, 8))
    export_lerobot(src, tmp_path / "lr", codec="h264-lossless")
    return tmp_path / "lr"


def _edit_json(path: Path, edit) -> None:
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))


@pytest.mark.parametrize("damage, message", [
    (lambda r: (r / lf.INFO_PATH).unlink(), "no meta/info.json"),
    (lambda r: _edit_json(r / lf.INFO_PATH, lambda d: d.update(codebase_version="v2.1")),
     "codebase_version is 'v2.1'"),
    (lambda r: _edit_json(r / lf.INFO_PATH, lambda d: d.update(fps=7.5)), "positive integer"),
    (lambda r: (r / lf.INFO_PATH).write_text("{not json"), "cannot parse"),
    (lambda r: next(r.glob("videos/*/*/*.mp4")).unlink(), "is missing"),
    (lambda r: next(r.glob("videos/*/*/*.mp4")).write_bytes(b"\0" * 64), "decode"),
    (lambda r: next(r.glob("data/*/*.parquet")).write_bytes(b"PAR1 broken"), "cannot read"),
    (lambda r: shutil.rmtree(r / "meta/episodes"), "no episode files"),
    (lambda r: _edit_json(r / lf.MREST_PATH, lambda d: d["episodes"].pop()), "records 1"),
    (lambda r: _edit_json(r / lf.MREST_PATH, lambda d: d["episodes"][1]["length"].update(
        force_torque=999)), "999 were recorded"),
])
def test_bad_dataset_is_one_clear_error_and_writes_nothing(export, tmp_path, capsys, damage,
                                                           message) -> None:
    damage(export)
    with pytest.raises(DatasetError, match=message):
        import_lerobot(export, tmp_path / "out")
    assert not (tmp_path / "out").exists()
    assert not list(tmp_path.glob(".out.partial-*"))
    assert main(["data", "import", "--format", "lerobot", str(export), str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message.split("'")[0] in err


def test_tampered_window_sample_is_caught(export, tmp_path) -> None:
    path = next(export.glob("data/*/*.parquet"))
    t = pq.read_table(path)
    col = t.column("t_ns.force_torque").combine_chunks()
    vals = col.flatten().to_numpy().copy()
    # a sample seen in two overlapping windows now has two capture times
    idx = t.column("sample_index.force_torque").combine_chunks().flatten().to_numpy()
    first = int(np.flatnonzero(idx == 3)[0])
    vals[first] += 1
    new = pa.FixedSizeListArray.from_arrays(pa.array(vals), col.type.list_size)
    pq.write_table(t.set_column(t.schema.get_field_index("t_ns.force_torque"),
                                "t_ns.force_torque", new), path)
    with pytest.raises(DatasetError, match="two capture times"):
        import_lerobot(export, tmp_path / "out")


def test_existing_output_is_left_alone(export, tmp_path) -> None:
    out = tmp_path / "mine"
    out.mkdir()
    (out / "x").write_text("keep")
    with pytest.raises(InputError, match="not an empty directory"):
        import_lerobot(export, out)
    assert (out / "x").read_text() == "keep" and len(list(out.iterdir())) == 1

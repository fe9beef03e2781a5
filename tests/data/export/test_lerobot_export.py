"""``mrest data export --format lerobot``: the v3.0 layout, read back with pyarrow and ffmpeg,
and a round trip through ``mrest data import`` that keeps every sample."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")
pc = pytest.importorskip("pyarrow.compute")

from mrest.cli import main  # noqa: E402
from mrest.data.errors import DatasetError  # noqa: E402
from mrest.data.export import lerobot as lr  # noqa: E402
from mrest.data.export import lerobot_format as lf  # noqa: E402
from mrest.data.export.lerobot_import import import_lerobot  # noqa: E402
from mrest.data.store import Dataset, DatasetWriter  # noqa: E402
from mrest.data.synthetic import write_synthetic_dataset  # noqa: E402
from mrest.errors import InputError  # noqa: E402
from mrest.schedule import tick_time_ns  # noqa: E402
from mrest.streams import StreamKind, StreamSpec  # noqa: E402


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("lerobot_src")
    return write_synthetic_dataset(root / "ds", episodes=3, seconds=1.0, image_hw=(16, 16),
                                   splits=("train", "train", "heldout"), drop_prob=0.1)


@pytest.fixture(scope="module")
def lossless_export(synthetic, tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("lerobot_out") / "lr"
    return out, lr.export_lerobot(synthetic, out, codec="h264-lossless")


def _data(root: Path):
    return pa.concat_tables([pq.read_table(p) for p in sorted((root / "data").glob("*/*.parquet"))])


def assert_same_store(a: Dataset, b: Dataset, pixel_exact: bool = True) -> None:
    assert list(a.streams) == list(b.streams)
    assert a.streams == b.streams
    assert len(a.episodes) == len(b.episodes)
    for ea, eb in zip(a.episodes, b.episodes, strict=True):
        assert (ea.instruction, ea.split, ea.task, ea.meta, ea.t_end_ns, ea.length) == \
            (eb.instruction, eb.split, eb.task, eb.meta, eb.t_end_ns, eb.length)
        for name, spec in a.streams.items():
            np.testing.assert_array_equal(a.times(ea.index, name), b.times(eb.index, name))
            if spec.kind != StreamKind.RGB or pixel_exact:
                np.testing.assert_array_equal(a.read(ea.index, name), b.read(eb.index, name))


def test_info_json_declares_v3_layout_fps_and_features(lossless_export, synthetic) -> None:
    out, summary = lossless_export
    info = json.loads((out / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert info["fps"] == 75 == summary["fps"]  # the action rate
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == \
        "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    assert info["total_episodes"] == 3 and info["total_tasks"] == 3
    assert info["splits"] == {"train": "0:2", "heldout": "2:3"}
    f = info["features"]
    w = summary["windows"]
    assert w["action"] == 1 and w["force_torque"] >= 4  # 250 Hz into 75 fps frames
    assert f["action"] == {"dtype": "float32", "shape": [7],
                           "names": [f"action_{i}" for i in range(7)]}
    assert f["observation.force_torque"]["shape"] == [w["force_torque"], 6]
    assert f["t_ns.force_torque"] == {"dtype": "int64", "shape": [w["force_torque"]],
                                      "names": None}
    assert f["t_ns.action"]["shape"] == [1]
    cam = f["observation.images.wrist_rgb"]
    assert cam["dtype"] == "video" and cam["shape"] == [16, 16, 3]
    assert cam["names"] == ["height", "width", "channels"]
    assert cam["info"]["video.fps"] == 75 and cam["info"]["video.codec"] == "h264"
    assert f["observation.state"]["shape"] == [14]  # latest force-torque + proprio
    for key in lf.DEFAULT_FEATURES:
        assert key in f
    # one MP4 per camera, one parquet data file, one episodes file
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*.mp4")) == [
        "videos/observation.images.third_person_rgb/chunk-000/file-000.mp4",
        "videos/observation.images.wrist_rgb/chunk-000/file-000.mp4"]
    assert [p.relative_to(out).as_posix() for p in out.glob("data/*/*")] == \
        ["data/chunk-000/file-000.parquet"]
    stats = json.loads((out / "meta/stats.json").read_text())
    assert np.array(stats["observation.images.wrist_rgb"]["mean"]).shape == (3, 1, 1)
    assert len(stats["action"]["mean"]) == 7 and stats["action"]["count"] == [info["total_frames"]]


def test_validates_against_the_layout_with_pyarrow_and_ffmpeg(lossless_export) -> None:
    out, summary = lossless_export
    got = lf.validate_lerobot(out)
    assert got["episodes"] == 3 and got["frames"] == summary["frames"] and got["videos"] == 2
    # the pieces LeRobot's loader reads, read here with plain pyarrow
    eps = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["episode_index"] for e in eps] == [0, 1, 2]
    assert eps[0]["dataset_from_index"] == 0
    assert eps[1]["dataset_from_index"] == eps[0]["dataset_to_index"]
    assert eps[1]["videos/observation.images.wrist_rgb/from_timestamp"] == \
        pytest.approx(eps[0]["length"] / 75)
    tasks = pq.read_table(out / "meta/tasks.parquet")
    pandas_meta = json.loads(tasks.schema.metadata[b"pandas"])
    assert pandas_meta["index_columns"] == ["__index_level_0__"]  # pd.read_parquet's index
    assert tasks.column("__index_level_0__").to_pylist()[0] == "pick up the red block"
    data = _data(out)
    assert data.schema.field("observation.force_torque").type == pa.list_(
        pa.list_(pa.float32(), 6), summary["windows"]["force_torque"])
    assert data.schema.field("action").type == pa.list_(pa.float32(), 7)
    assert data.num_rows == summary["frames"]
    # the decoder sees one frame per row at exactly k / fps, episodes back to back
    t = lf.video_frame_times(out / "videos/observation.images.wrist_rgb/chunk-000/file-000.mp4")
    np.testing.assert_allclose(t, np.arange(summary["frames"]) / 75, atol=1e-6)


def test_windows_hold_every_sample_at_its_true_capture_time(lossless_export, synthetic) -> None:
    out, summary = lossless_export
    ds = Dataset.open(synthetic)
    data = _data(out)
    w = summary["windows"]["force_torque"]
    for ep in ds.episodes:
        rows = data.filter(pc.equal(data.column("episode_index"), ep.index))
        k = rows.num_rows
        tau = tick_time_ns(np.arange(k), 75)
        idx = lf.from_arrow(rows.column("sample_index.force_torque"), (w,), "int64", "i")
        t = lf.from_arrow(rows.column("t_ns.force_torque"), (w,), "int64", "t")
        x = lf.from_arrow(rows.column("observation.force_torque"), (w, 6), "float32", "x")
        times, samples = ds.times(ep.index, "force_torque"), ds.read(ep.index, "force_torque")
        ok = idx >= 0
        assert set(idx[ok].tolist()) == set(range(times.size))  # nothing measured is lost
        np.testing.assert_array_equal(t[ok], times[idx[ok]])
        np.testing.assert_array_equal(x[ok], samples[idx[ok]])
        assert np.all(x[~ok] == 0) and np.all(t[~ok] == -1)
        # the schedule rule: the newest slot is the latest sample at or before the frame time
        assert np.all(t[:, -1][ok[:, -1]] <= tau[ok[:, -1]])
        newest = idx[:, -1]
        later = newest + 1 < times.size
        assert np.all(times[(newest + 1)[later]] > tau[later])
        # the action at the action rate: one sample per frame, captured at the frame time
        na = ep.length["action"]
        np.testing.assert_array_equal(rows.column("t_ns.action").to_numpy()[:na], tau[:na])


def test_round_trip_keeps_every_action_and_frame_bit_exact(lossless_export, synthetic,
                                                          tmp_path) -> None:
    out, _ = lossless_export
    summary = import_lerobot(out, tmp_path / "back")
    assert summary["mode"] == "multi-rate"
    back = Dataset.open(tmp_path / "back")
    assert_same_store(Dataset.open(synthetic), back, pixel_exact=True)
    assert back.suite == Dataset.open(synthetic).suite


def _smooth_dataset(path: Path, episodes: int = 2) -> Path:
    """Two 30 Hz cameras of smooth moving gradients (what lossy video is made for)."""
    specs = [StreamSpec("cam", StreamKind.RGB, (32, 48, 3), "uint8", 30.0),
             StreamSpec("action", StreamKind.ACTION, (2,), "float32", 10.0)]
    yy, xx = np.mgrid[0:32, 0:48]
    with DatasetWriter.create(path, specs, {"name": "smooth"}, durable=False) as w:
        for e in range(episodes):
            with w.episode("wave", "train", "wave") as ep:
                t = tick_time_ns(np.arange(30), 30.0) + 1_000_000
                img = np.stack([np.stack([(xx * 4 + k * 3) % 256, (yy * 6 + k) % 256,
                                          np.full_like(xx, 40 * e + k)], -1)
                                for k in range(30)]).astype(np.uint8)
                ep.add_many("cam", t, img)
                ta = tick_time_ns(np.arange(10), 10.0)
                ep.add_many("action", ta, np.random.default_rng(e).normal(size=(10, 2)))
                ep.commit(t_end_ns=int(t[-1]))
    return path


def test_lossy_h264_keeps_frame_count_and_times_exact_pixels_close(tmp_path) -> None:
    src = _smooth_dataset(tmp_path / "ds")
    s = lr.export_lerobot(src, tmp_path / "lr", fps=30)  # default codec: h264 yuv420p
    assert s["codec"] == "h264" and s["fps"] == 30
    lf.validate_lerobot(tmp_path / "lr")
    import_lerobot(tmp_path / "lr", tmp_path / "back")
    a, b = Dataset.open(src), Dataset.open(tmp_path / "back")
    assert_same_store(a, b, pixel_exact=False)
    for e in range(2):
        err = np.abs(a.read(e, "cam").astype(float) - b.read(e, "cam").astype(float))
        assert err.mean() < 3.0, err.mean()  # mean absolute error in 0..255 levels


def test_fps_option_refuses_to_drop_camera_images_unless_asked(synthetic, tmp_path) -> None:
    with pytest.raises(DatasetError, match="dropped.*--fps") as e:
        lr.export_lerobot(synthetic, tmp_path / "lr20", fps=20)
    assert "third_person_rgb" in str(e.value)
    assert not (tmp_path / "lr20").exists()
    s = lr.export_lerobot(synthetic, tmp_path / "lr20", fps=20, codec="h264-lossless",
                          allow_dropped_frames=True)
    assert s["fps"] == 20 and s["dropped_camera_images"]["wrist_rgb"] > 0
    assert s["windows"]["action"] >= 4  # 75 Hz actions as windows of 20 fps frames
    import_lerobot(tmp_path / "lr20", tmp_path / "back")
    a, b = Dataset.open(synthetic), Dataset.open(tmp_path / "back")
    for ep in a.episodes:
        np.testing.assert_array_equal(a.read(ep.index, "action"), b.read(ep.index, "action"))
        ta, tb = a.times(ep.index, "wrist_rgb"), b.times(ep.index, "wrist_rgb")
        assert 0 < tb.size < ta.size and set(tb.tolist()) <= set(ta.tolist())


@pytest.mark.parametrize("fps", [7.5, 0, -3])
def test_non_integer_fps_is_one_clear_error(synthetic, tmp_path, fps) -> None:
    with pytest.raises(DatasetError, match="positive integer"):
        lr.export_lerobot(synthetic, tmp_path / "x", fps=fps)
    assert not (tmp_path / "x").exists()


def test_existing_output_is_never_written_into(synthetic, tmp_path, capsys) -> None:
    out = tmp_path / "mine"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(InputError, match="not an empty directory"):
        lr.export_lerobot(synthetic, out)
    assert main(["data", "export", "--format", "lerobot", str(synthetic), str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "not an empty directory" in err
    assert [p.name for p in out.iterdir()] == ["keep.txt"]


def test_an_existing_empty_directory_is_filled_in_place(synthetic, tmp_path) -> None:
    out = tmp_path / "empty"
    out.mkdir()
    inode = out.stat().st_ino
    lr.export_lerobot(synthetic, out, codec="h264-lossless")
    assert out.stat().st_ino == inode and (out / "meta/info.json").is_file()
    assert [p.name for p in tmp_path.iterdir()] == ["empty"]


def test_a_failure_midway_leaves_no_output(synthetic, tmp_path, monkeypatch) -> None:
    real = lr._episode
    calls = []

    def boom(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise DatasetError("disk full (simulated)")
        return real(*a, **k)

    monkeypatch.setattr(lr, "_episode", boom)
    with pytest.raises(DatasetError, match="simulated"):
        lr.export_lerobot(synthetic, tmp_path / "lr", codec="h264-lossless")
    assert list(tmp_path.iterdir()) == []  # neither OUT nor the partial directory


def test_cli_export_then_import(synthetic, tmp_path, capsys) -> None:
    out = tmp_path / "lr"
    assert main(["data", "export", "--format", "lerobot", str(synthetic), str(out),
                 "--lossless", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["codec"] == "h264-lossless" and s["episodes"] == 3
    assert main(["data", "import", "--format", "lerobot", str(out), str(tmp_path / "b")]) == 0
    assert "multi-rate" in capsys.readouterr().out
    assert_same_store(Dataset.open(synthetic), Dataset.open(tmp_path / "b"))


@pytest.mark.slow
def test_collected_coarse_episodes_round_trip(tmp_path) -> None:
    from mrest.envs.collect import CollectConfig, collect

    collect(CollectConfig(suite="coarse", episodes=2, out=str(tmp_path / "coarse")))
    s = lr.export_lerobot(tmp_path / "coarse", tmp_path / "lr")
    assert s["fps"] == 75 and s["dropped_camera_images"] == {"third_person_rgb": 0,
                                                             "wrist_rgb": 0}
    lf.validate_lerobot(tmp_path / "lr")
    import_lerobot(tmp_path / "lr", tmp_path / "back")
    a, b = Dataset.open(tmp_path / "coarse"), Dataset.open(tmp_path / "back")
    assert_same_store(a, b, pixel_exact=False)  # every action, every time: bit-exact
    for ep in a.episodes:
        for cam in ("third_person_rgb", "wrist_rgb"):
            x, y = a.read(ep.index, cam).astype(float), b.read(ep.index, cam).astype(float)
            mse = np.mean((x - y) ** 2)
            assert np.abs(x - y).mean() < 8.0 and 10 * np.log10(255**2 / mse) > 24.0

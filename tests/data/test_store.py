"""The multi-rate store: round trip, append, validation errors that name episode and stream."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mrest.data import layout
from mrest.data.store import Dataset, DatasetError, DatasetWriter
from mrest.data.synthetic import synthetic_streams, write_synthetic_dataset
from mrest.streams import StreamKind, StreamSpec

SPECS = [
    StreamSpec("cam", StreamKind.RGB, (4, 4, 3), "uint8", 30.0),
    StreamSpec("ft", StreamKind.FORCE_TORQUE, (6,), "float32", 250.0),
]


def _write_episode(w: DatasetWriter, n_cam: int, n_ft: int, seed: int) -> dict[str, tuple]:
    rng = np.random.default_rng(seed)
    cam_t = np.arange(n_cam, dtype=np.int64) * 33_333_333
    cam = rng.integers(0, 256, (n_cam, 4, 4, 3), dtype=np.uint8)
    ft_t = np.arange(n_ft, dtype=np.int64) * 4_000_000 + 7
    ft = rng.normal(size=(n_ft, 6)).astype(np.float32)
    with w.episode(f"instruction {seed}", split="train", task="t", meta={"seed": seed}) as ep:
        for i in range(n_cam):
            ep.add("cam", int(cam_t[i]), cam[i])
        ep.add_many("ft", ft_t, ft)
    return {"cam": (cam_t, cam), "ft": (ft_t, ft)}


def test_round_trip_byte_equal_and_append(tmp_path: Path) -> None:
    path = tmp_path / "ds"
    written = []
    with DatasetWriter.create(path, SPECS, suite={"name": "unit"}) as w:
        written.append(_write_episode(w, 5, 300, seed=0))
        written.append(_write_episode(w, 0, 2000, seed=1))  # no camera frames at all
    with DatasetWriter.open_append(path, SPECS) as w:
        written.append(_write_episode(w, 200, 3, seed=2))   # several chunks of cam
    ds = Dataset.open(path)
    assert [e.index for e in ds.episodes] == [0, 1, 2]
    assert ds.episodes[2].instruction == "instruction 2" and ds.episodes[2].meta == {"seed": 2}
    assert ds.suite == {"name": "unit"}
    for ep, streams in enumerate(written):
        for name, (t, x) in streams.items():
            assert ds.episodes[ep].length[name] == len(t)
            np.testing.assert_array_equal(ds.times(ep, name), t)
            got = ds.read(ep, name)
            assert got.dtype == x.dtype and got.tobytes() == x.tobytes()
    assert ds.read(1, "cam").shape == (0, 4, 4, 3)


def test_read_index_forms_and_missing_gives_zeros(tmp_path: Path) -> None:
    path = tmp_path / "ds"
    with DatasetWriter.create(path, SPECS, suite={}) as w:
        streams = _write_episode(w, 200, 10, seed=3)
    ds = Dataset.open(path)
    cam = streams["cam"][1]
    idx = np.array([[-1, 0], [199, 130]])
    got = ds.read(0, "cam", idx)
    assert got.shape == (2, 2, 4, 4, 3)
    assert not got[0, 0].any()
    np.testing.assert_array_equal(got[1, 1], cam[130])
    np.testing.assert_array_equal(ds.read(0, "cam", 17), cam[17])
    np.testing.assert_array_equal(ds.read(0, "cam", slice(120, 140)), cam[120:140])
    np.testing.assert_array_equal(ds.read(0, "cam", slice(0, 200, 7)), cam[::7])
    with pytest.raises(DatasetError, match="stream 'cam'.*out of range"):
        ds.read(0, "cam", np.array([200]))


def test_committed_episodes_start_on_chunk_boundaries(tmp_path: Path) -> None:
    path = tmp_path / "ds"
    with DatasetWriter.create(path, SPECS, suite={}) as w:
        _write_episode(w, 3, 5, seed=0)
        _write_episode(w, 3, 5, seed=1)
    doc = json.loads((path / layout.META_FILE).read_text())
    block = layout.block_length(SPECS[0])
    assert [e["streams"]["cam"]["start"] for e in doc["episodes"]] == [0, block]
    # plain zarr readers find the episode boundaries in each stream group
    import zarr

    bounds = zarr.open_group(path, mode="r")["streams/cam/episode_bounds"][:]
    assert bounds.tolist() == [[0, 3], [block, block + 3]]


def test_abort_on_exception_keeps_dataset_unchanged(tmp_path: Path) -> None:
    path = tmp_path / "ds"
    with DatasetWriter.create(path, SPECS, suite={}) as w:
        first = _write_episode(w, 5, 5, seed=0)
        cam_dir = layout.stream_dir(path, "cam") / "data"
        with pytest.raises(RuntimeError), w.episode("x", "train", "t") as ep:
            ep.add_many("cam", np.arange(3000) * 10, np.ones((3000, 4, 4, 3), np.uint8))
            assert layout.chunk_file(cam_dir, 2, 4).is_file()  # 2 whole chunks flushed
            raise RuntimeError("robot fell over")
        assert not layout.chunk_file(cam_dir, 1, 4).exists()
        assert not layout.chunk_file(cam_dir, 2, 4).exists()
        second = _write_episode(w, 2, 2, seed=1)
    ds = Dataset.open(path)
    assert len(ds) == 2
    np.testing.assert_array_equal(ds.read(0, "cam"), first["cam"][1])
    np.testing.assert_array_equal(ds.read(1, "cam"), second["cam"][1])


def test_death_while_writing_bounds_row_keeps_committed_episodes_readable(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The derived episode_bounds row is written before the document commits the episode, so
    dying while it is written (after the array was resized) leaves a dataset whose committed
    episodes all read and validate, and the dying episode absent."""
    path = tmp_path / "ds"
    with DatasetWriter.create(path, SPECS, suite={}) as w:
        first = _write_episode(w, 5, 5, seed=0)
    w = DatasetWriter.open_append(path)

    import zarr

    real_setitem = zarr.Array.__setitem__

    def die_writing_bounds(arr, key, value):  # resized, then killed before the row lands
        if arr.path.endswith(layout.BOUNDS_ARRAY):
            raise SystemExit("killed while writing episode_bounds")
        real_setitem(arr, key, value)

    monkeypatch.setattr(zarr.Array, "__setitem__", die_writing_bounds)
    with pytest.raises(SystemExit):
        _write_episode(w, 40, 300, seed=1)
    monkeypatch.undo()
    ds = Dataset.open(path)  # validates, including the derived bounds rows
    assert len(ds) == 1
    np.testing.assert_array_equal(ds.read(0, "cam"), first["cam"][1])
    ds.validate()


def test_add_rejects_shape_dtype_time_and_unknown_stream(tmp_path: Path) -> None:
    with DatasetWriter.create(tmp_path / "ds", SPECS, suite={}) as w, \
            w.episode("x", "train", "t") as ep:
        with pytest.raises(DatasetError, match=r"episode 0 .*stream 'cam'.*shape"):
            ep.add("cam", 0, np.zeros((4, 4, 4), np.uint8))
        with pytest.raises(DatasetError, match=r"episode 0 .*stream 'cam'.*dtype float32"):
            ep.add("cam", 0, np.zeros((4, 4, 3), np.float32))
        with pytest.raises(DatasetError, match=r"stream 'ft'.*shape"):
            ep.add_many("ft", np.arange(3), np.zeros((3, 5), np.float32))
        ep.add("ft", 100, np.zeros(6))  # float64 -> float32 is accepted
        with pytest.raises(DatasetError, match=r"stream 'ft'.*not monotonic"):
            ep.add("ft", 99, np.zeros(6, np.float32))
        with pytest.raises(DatasetError, match=r"stream 'ft'.*not monotonic"):
            ep.add_many("ft", np.array([200, 150]), np.zeros((2, 6), np.float32))
        with pytest.raises(DatasetError, match=r"stream 'ft'.*negative"):
            ep.add_many("ft", np.array([-5]), np.zeros((1, 6), np.float32))
        with pytest.raises(DatasetError, match=r"stream 'depth'.*unknown stream"):
            ep.add("depth", 0, np.zeros(1))


def test_append_with_different_specs_names_the_stream(tmp_path: Path) -> None:
    path = tmp_path / "ds"
    DatasetWriter.create(path, SPECS, suite={}).close()
    changed = [SPECS[0], StreamSpec("ft", StreamKind.FORCE_TORQUE, (6,), "float32", 500.0)]
    with pytest.raises(DatasetError, match="stream 'ft'.*differs"):
        DatasetWriter.open_append(path, changed)
    with pytest.raises(DatasetError, match="stream 'extra'"):
        DatasetWriter.open_append(path, [*SPECS, StreamSpec("extra", "state", (1,), "f4", 1.0)])
    with pytest.raises(DatasetError, match="not an empty directory"):
        DatasetWriter.create(path, SPECS, suite={})


def test_one_writer_at_a_time(tmp_path: Path) -> None:
    path = tmp_path / "ds"
    with DatasetWriter.create(path, SPECS, suite={}), \
            pytest.raises(DatasetError, match="another process"):
        DatasetWriter.open_append(path)
    DatasetWriter.open_append(path).close()  # lock released on close


def _corrupt_doc(path: Path, edit) -> None:
    meta = path / layout.META_FILE
    doc = json.loads(meta.read_text())
    edit(doc)
    meta.write_text(json.dumps(doc))


def test_reader_rejects_unknown_version_and_missing_stream(tmp_path: Path) -> None:
    path = write_synthetic_dataset(tmp_path / "ds", episodes=2, seconds=0.5, image_hw=(8, 8))
    _corrupt_doc(path, lambda d: d.__setitem__("format_version", 99))
    with pytest.raises(DatasetError, match="unknown format version 99"):
        Dataset.open(path)
    _corrupt_doc(path, lambda d: d.__setitem__("format_version", layout.FORMAT_VERSION))
    _corrupt_doc(path, lambda d: d["episodes"][1]["streams"].pop("proprio"))
    with pytest.raises(DatasetError, match="episode 1, stream 'proprio': stream missing"):
        Dataset.open(path, validate=False)


def test_reader_rejects_spec_mismatch_with_store(tmp_path: Path) -> None:
    path = write_synthetic_dataset(tmp_path / "ds", episodes=1, seconds=0.5, image_hw=(8, 8))

    def edit(d):
        d["streams"][2]["shape"] = [7]
    _corrupt_doc(path, edit)
    with pytest.raises(DatasetError, match="stream 'force_torque'.*spec says float32"):
        Dataset.open(path, validate=False)


def test_non_monotonic_time_on_disk_is_detected(tmp_path: Path) -> None:
    import zarr

    path = write_synthetic_dataset(tmp_path / "ds", episodes=2, seconds=0.5, image_hw=(8, 8))
    ds = Dataset.open(path)
    start = ds._extents[1]["proprio"].start
    arr = zarr.open_array(path / "streams/proprio/t_ns", mode="r+")
    t = arr[start:start + 4]
    arr[start:start + 4] = t[::-1]
    # Also fix the checksum so that only the time order is wrong.
    block = layout.block_length(synthetic_streams((8, 8))[3])
    fixed = layout.crc32(arr[start:start + min(block, ds.episodes[1].length["proprio"])])
    _corrupt_doc(path, lambda d: d["episodes"][1]["streams"]["proprio"]["crc_t"]
                 .__setitem__(0, fixed))
    with pytest.raises(DatasetError, match="episode 1, stream 'proprio': timestamps not monotonic"):
        Dataset.open(path)


def _chunk(path: Path, stream: str, array: str, block_index: int) -> Path:
    ndim = 1 if array == "t_ns" else 4
    return layout.chunk_file(layout.stream_dir(path, stream) / array, block_index, ndim)


def _damage(f: Path, damage: str) -> None:
    raw = f.read_bytes()
    if damage == "truncate":
        f.write_bytes(raw[: len(raw) // 2])
    elif damage == "flip":
        f.write_bytes(raw[:-8] + bytes(b ^ 0xFF for b in raw[-8:]))
    else:
        f.unlink()


@pytest.mark.parametrize("damage", ["truncate", "flip", "delete"])
def test_damaged_chunk_is_detected_never_returned(tmp_path: Path, damage: str) -> None:
    path = write_synthetic_dataset(tmp_path / "ds", episodes=3, seconds=0.5, image_hw=(8, 8))
    f = _chunk(path, "wrist_rgb", "data", 1)  # episode 1 owns chunk 1
    _damage(f, damage)
    with pytest.raises(DatasetError, match="episode 1, stream 'wrist_rgb'"):
        Dataset.open(path)
    ds = Dataset.open(path, validate=False)
    np.testing.assert_array_equal(ds.read(0, "wrist_rgb")[:, 0, 0, 0],
                                  np.arange(ds.episodes[0].length["wrist_rgb"]) % 256)
    with pytest.raises(DatasetError, match="episode 1, stream 'wrist_rgb'.*corrupted or truncated"):
        ds.read(1, "wrist_rgb", np.array([0]))


def test_truncated_time_chunk_is_detected(tmp_path: Path) -> None:
    path = write_synthetic_dataset(tmp_path / "ds", episodes=2, seconds=0.5, image_hw=(8, 8))
    f = _chunk(path, "force_torque", "t_ns", 0)
    f.write_bytes(f.read_bytes()[:10])
    ds = Dataset.open(path, validate=False)
    with pytest.raises(DatasetError, match="episode 0, stream 'force_torque'"):
        ds.times(0, "force_torque")


def test_dataset_pickles_without_handles(tmp_path: Path) -> None:
    import pickle

    path = write_synthetic_dataset(tmp_path / "ds", episodes=1, seconds=0.3, image_hw=(8, 8))
    ds = Dataset.open(path)
    ds.read(0, "wrist_rgb")
    clone = pickle.loads(pickle.dumps(ds))
    np.testing.assert_array_equal(clone.read(0, "wrist_rgb"), ds.read(0, "wrist_rgb"))


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(lengths=st.lists(st.integers(0, 300), min_size=1, max_size=4), data=st.data())
def test_reads_match_numpy_reference_for_any_lengths_and_indices(lengths, data) -> None:
    import tempfile

    spec = StreamSpec("v", StreamKind.PROPRIO, (3,), "float32", 100.0)
    spec_img = StreamSpec("im", StreamKind.RGB, (2, 2, 3), "uint8", 30.0)  # block 1024
    ref = []
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "ds"
        with DatasetWriter.create(path, [spec, spec_img], suite={}, durable=False) as w:
            for i, n in enumerate(lengths):
                x = np.arange(n * 3, dtype=np.float32).reshape(n, 3) + 1000 * i
                with w.episode("x", "train", "t") as ep:
                    ep.add_many("v", np.arange(n) * 10, x)
                ref.append(x)
        ds = Dataset.open(path)
        for i, x in enumerate(ref):
            n = len(x)
            np.testing.assert_array_equal(ds.read(i, "v"), x)
            idx = np.array(data.draw(st.lists(st.integers(-1, max(n - 1, -1)), max_size=20)),
                           dtype=np.int64)
            want = np.zeros((idx.size, 3), np.float32)
            want[idx >= 0] = x[idx[idx >= 0]]
            np.testing.assert_array_equal(ds.read(i, "v", idx), want)
            assert ds.read(i, "im").shape == (0, 2, 2, 3)


def test_reader_is_unaffected_by_a_concurrent_writer(tmp_path: Path) -> None:
    path = tmp_path / "ds"
    with DatasetWriter.create(path, SPECS, suite={}) as w:
        first = _write_episode(w, 50, 2500, seed=0)
        ds = Dataset.open(path)
        ep = w.episode("in progress", "train", "t")
        ep.add_many("ft", np.arange(3000), np.ones((3000, 6), np.float32))  # flushed chunks
        assert len(Dataset.open(path)) == 1  # uncommitted work is invisible
        ep.commit()
        assert ds.read(0, "ft").tobytes() == first["ft"][1].tobytes()
        assert len(ds) == 1 and len(Dataset.open(path)) == 2


def test_recorder_misuse_and_open_or_create(tmp_path: Path) -> None:
    path = tmp_path / "ds"
    with pytest.raises(DatasetError, match="suite must be JSON"):
        DatasetWriter.create(path, SPECS, suite={"f": object()})
    with DatasetWriter.open_or_create(path, SPECS, suite={"v": 1}) as w:
        ep = w.episode("a", "train", "t")
        with pytest.raises(DatasetError, match="still being recorded"):
            w.episode("b", "train", "t")
        assert ep.commit() == 0
        with pytest.raises(DatasetError, match="already committed"):
            ep.add("ft", 0, np.zeros(6, np.float32))
        with pytest.raises(DatasetError, match="JSON"):
            w.episode("c", "train", "t", meta={"x": {1, 2}})
    with DatasetWriter.open_or_create(path, SPECS, suite={"v": 2}) as w:
        assert w.num_episodes == 1 and w.suite == {"v": 1}


def test_bulk_reads_give_the_single_reads(tmp_path: Path) -> None:
    path = write_synthetic_dataset(tmp_path / "ds", episodes=4, seconds=0.7, image_hw=(8, 8))
    one, bulk = Dataset.open(path), Dataset.open(path)
    names = list(one.streams)
    bulk.prefetch(names, [0, 2, 3], data=["proprio", "force_torque"])
    for e in (0, 2, 3):
        for s in names:
            np.testing.assert_array_equal(bulk.times(e, s), one.times(e, s))
        np.testing.assert_array_equal(bulk.read(e, "proprio"), one.read(e, "proprio"))
    # answered from memory: no store reads left for the prefetched streams
    bulk._arrays = {}
    np.testing.assert_array_equal(bulk.read(3, "force_torque")[2:5],
                                  one.read(3, "force_torque")[2:5])
    many = Dataset.open(path).read_episodes("wrist_rgb", [3, 0, 1])
    for e, arr in zip([3, 0, 1], many, strict=True):
        np.testing.assert_array_equal(arr, one.read(e, "wrist_rgb"))


@pytest.mark.parametrize("damage", ["truncate", "flip", "delete"])
def test_bulk_reads_name_the_damaged_episode_and_skip_the_others(tmp_path: Path,
                                                                 damage: str) -> None:
    path = write_synthetic_dataset(tmp_path / "ds", episodes=3, seconds=0.5, image_hw=(8, 8))
    f = _chunk(path, "wrist_rgb", "data", 1)  # episode 1 owns chunk 1
    _damage(f, damage)
    ds = Dataset.open(path, validate=False)
    with pytest.raises(DatasetError, match="episode 1, stream 'wrist_rgb'"):
        ds.read_episodes("wrist_rgb", [0, 1, 2])
    good = ds.read_episodes("wrist_rgb", [0, 2])
    np.testing.assert_array_equal(good[1], Dataset.open(path, validate=False).read(2, "wrist_rgb"))
    ds.prefetch(["wrist_rgb"], [0, 2], data=["wrist_rgb"])
    np.testing.assert_array_equal(ds.read(0, "wrist_rgb")[:, 0, 0, 0],
                                  np.arange(ds.episodes[0].length["wrist_rgb"]) % 256)

"""The reference FINO-Net reading logic (``fixtures.reference_walk``: pandas, ``.str.split("_")``, ``int()``
lookups, the fixed crop, uint8 depth, front-padded int32 MFCCs) finds every episode of a dataset in our
layout, and FailureDataset with ``PreprocessConfig.reference()`` gives the same tensors.

``check_reference_walk(root)`` is the reusable check: run it on any ``fino-sim generate --size 640`` output.
"""
import shutil

import numpy as np
import pytest

from fino_sim.data import layout as L
from fino_sim.data.fixtures import (
    check_reference_walk,
    make_generated_like_fixture,
    reference_inputs,
    reference_walk,
)
from fino_sim.data.preprocess import PreprocessConfig
from fino_sim.data.reader import FailureDataset


@pytest.fixture(scope="module")
def gen_fx(datasets):
    """make_generated_like_fixture's defaults, shared by the session (conftest.py): read, never changed."""
    return datasets.generated()


@pytest.fixture(scope="module")
def gen640(tmp_path_factory):
    """640x480 frames, 11 a bag (the fixture's phases need at least 9; its default 16 take a second longer to write)."""
    return make_generated_like_fixture(tmp_path_factory.mktemp("gen640") / "sim", size=640, n_frames=11)


def assert_reference_tensors_match(root, walk) -> int:
    """FailureDataset(reference()) and reference_inputs agree on every episode for the frames the dataset drew."""
    ds = FailureDataset(root, split="all", preprocess=PreprocessConfig.reference())
    walked = {f"{e['action']}/{e['bag']}": e for e in walk}
    assert {r.key for r in ds.episodes} == set(walked)
    for i, rec in enumerate(ds.episodes):
        item = ds[i]
        ref = reference_inputs(walked[rec.key], item["frames"].tolist())
        assert ref["rgb"].shape == (8, 3, 224, 224) and ref["depth"].shape == (8, 1, 224, 224)
        np.testing.assert_array_equal(item["rgb"].numpy(), ref["rgb"])        # uint8 / 255 on both sides
        np.testing.assert_array_equal(item["depth"].numpy(), ref["depth"])    # np.uint8(d / d.max() * 255) / 255
        assert ref["audio"].shape == (3500, 20) and ref["audio"].dtype == np.int32
        np.testing.assert_array_equal(item["audio"].numpy(), ref["audio"].T.astype(np.float32))
        assert not item["audio"][:, :100].any() and item["audio"][:, -1].any()     # front padding
    return len(ds)


def test_reference_walk_finds_every_episode(gen_fx):
    walk = check_reference_walk(gen_fx.root, allow_padding=True)
    assert sorted((e["action"], e["bag"]) for e in walk) == sorted((e.task, e.bag) for e in gen_fx.episodes)
    for e in walk:
        ep = gen_fx.episode(e["action"], e["bag"])
        assert (e["name"], e["label"], e["start"]) == (ep.name, ep.label, ep.start)
        assert e["n_png"] == e["n_txt"] == ep.n_frames
        assert [round(f["stamp"], 6) for f in e["frames"]] == [round(i / 10, 6) for i in range(ep.n_frames)]
        assert e["frame_size"] == (224, 224) and e["crop_padding"] == pytest.approx(1 - 4 * 64 / 224 ** 2)


def test_the_check_refuses_224_frames_whose_crop_is_padding(gen_fx):
    expected = (r"place/1: the crop \(220, 160, 444, 384\) is 99\.5 % padding on its 224x224 frames "
                r"\(generate with --size 640\)")
    with pytest.raises(AssertionError, match=expected):
        check_reference_walk(gen_fx.root)


def test_reader_and_reference_walk_agree_on_every_file(gen_fx):
    ds = FailureDataset(gen_fx.root, split="all")
    walked = {f"{e['action']}/{e['bag']}": e for e in reference_walk(gen_fx.root)}
    assert {r.key for r in ds.episodes} == set(walked)
    for rec in ds.episodes:
        e = walked[rec.key]
        assert [str(p) for p in rec.rgb] == [f["rgb"] for f in e["frames"]]
        assert [str(p) for p in rec.stamps] == [f["stamp_file"] for f in e["frames"]]
        assert [str(p) for p in rec.depth] == [f["depth"] for f in e["frames"]]
        assert str(rec.audio) == e["wav"] and (rec.label, rec.start, rec.name) == (e["label"], e["start"], e["name"])
        assert rec.timestamps.tolist() == [f["stamp"] for f in e["frames"]]


def test_640_frames_give_the_reference_tensors_with_no_padding(gen640):
    walk = check_reference_walk(gen640.root)
    assert {e["crop_padding"] for e in walk} == {0.0} and {e["frame_size"] for e in walk} == {(640, 480)}
    assert assert_reference_tensors_match(gen640.root, walk) == len(gen640.episodes)


def test_the_default_preprocessing_is_the_references_scale(gen640):
    """Same frames: RGB equal, depth within one uint8 step (the default does not truncate), MFCCs within 1."""
    ref = FailureDataset(gen640.root, split="all", preprocess=PreprocessConfig.reference())
    default = FailureDataset(gen640.root, split="all", preprocess=PreprocessConfig(use_recorded_phases=False))
    for i in range(len(ref)):
        a, b = ref[i], default[i]
        assert np.array_equal(a["frames"], b["frames"]) and np.array_equal(a["rgb"], b["rgb"])
        gap = (b["depth"] - a["depth"]).numpy()
        assert 0 <= gap.min() and gap.max() < 1 / 255 and gap.max() > 0
        audio_gap = (b["audio"] - a["audio"]).abs().numpy()
        assert audio_gap.max() < 1 and audio_gap.max() > 0


def test_reference_tensors_on_the_real_layout_with_suffixed_names(datasets, tmp_path):
    root = tmp_path / "real"
    shutil.copytree(datasets.real(9).root, root)
    for task in ("push", "pour"):                       # names and start as the reference code expects them
        ann = L.annotation_path(root, task)
        rows = [r for r in ann.read_text().splitlines()[1:] if r.strip()]
        ann.write_text("name,label,start\n" + "".join(f"{r.split(',')[0]}_a,{r.split(',')[1]},-1\n" for r in rows))
    shutil.copy(L.audio_path(root, "push", "3"), L.audio_path(root, "pour", "12"))    # every bag has audio
    walk = check_reference_walk(root)
    assert assert_reference_tensors_match(root, walk) == 6


def test_the_check_fails_on_a_broken_dataset(gen_fx, tmp_path):
    root = tmp_path / "sim"
    shutil.copytree(gen_fx.root, root)
    gone = L.depth_dir(root, "place", "2") / f"{L.frame_name(4)}.tiff"
    gone.unlink()
    (L.audio_path(root, "put_on", "1")).unlink()
    ann = L.annotation_path(root, "place")
    ann.write_text("\n".join(line for line in ann.read_text().splitlines() if not line.startswith("3_")) + "\n")
    with pytest.raises(AssertionError) as err:
        check_reference_walk(root, allow_padding=True)
    msg = str(err.value)
    assert str(gone) in msg and "put_on/1: no audio" in msg
    assert "place/3: in episodes.jsonl, not found by the walk" in msg
    assert "place/3: bag folder without an annotation row" in msg


def test_the_reference_logic_fails_on_plain_names_and_needs_start(datasets, tmp_path):
    with pytest.raises(AttributeError, match="Can only use .str accessor with string values"):
        reference_walk(datasets.generated(names="plain").root)
    root = tmp_path / "real"
    shutil.copytree(datasets.real(9).root, root)                     # the released form: plain names, no start
    with pytest.raises(AttributeError, match=".str accessor"):
        reference_walk(root)
    for task in ("push", "pour"):
        ann = L.annotation_path(root, task)
        ann.write_text("name,label\n" + "".join(f"{r.split(',')[0]}_x,{r.split(',')[1]}\n"
                                               for r in ann.read_text().splitlines()[1:] if r.strip()))
    with pytest.raises(KeyError, match="start"):
        reference_walk(root)

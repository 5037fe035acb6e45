"""The reference FINO-Net reading logic (written from the FAILURE README's layout description) finds
every episode of a dataset in our layout; FailureDataset finds the same files.

``check_reference_walk(root)`` is the reusable check: run it on any ``fino-sim generate`` output.
"""
import shutil

import pytest

from fino_sim.data import layout as L
from fino_sim.data.fixtures import check_reference_walk, make_generated_like_fixture, make_real_fixture, reference_walk
from fino_sim.data.reader import FailureDataset


@pytest.fixture(scope="module")
def gen_fx(tmp_path_factory):
    return make_generated_like_fixture(tmp_path_factory.mktemp("gen") / "sim")


def test_reference_walk_finds_every_episode(gen_fx):
    walk = check_reference_walk(gen_fx.root)
    assert sorted((e["action"], e["bag"]) for e in walk) == sorted((e.task, e.bag) for e in gen_fx.episodes)
    for e in walk:
        ep = gen_fx.episode(e["action"], e["bag"])
        assert (e["label"], e["start"], e["n_png"], e["n_txt"]) == (ep.label, ep.start, ep.n_frames, ep.n_frames)
        assert [round(f["stamp"], 6) for f in e["frames"]] == [round(i / 10, 6) for i in range(ep.n_frames)]


def test_reader_and_reference_walk_agree_on_every_file(gen_fx):
    ds = FailureDataset(gen_fx.root, split="all")
    walked = {f"{e['action']}/{e['bag']}": e for e in reference_walk(gen_fx.root)}
    assert {r.key for r in ds.episodes} == set(walked)
    for rec in ds.episodes:
        e = walked[rec.key]
        assert [str(p) for p in rec.rgb] == [f["rgb"] for f in e["frames"]]
        assert [str(p) for p in rec.stamps] == [f["stamp_file"] for f in e["frames"]]
        assert [str(p) for p in rec.depth] == [f["depth"] for f in e["frames"]]
        assert str(rec.audio) == e["wav"] and rec.label == e["label"] and rec.start == e["start"]
        assert rec.timestamps.tolist() == [f["stamp"] for f in e["frames"]]


def test_the_check_fails_on_a_broken_dataset(gen_fx, tmp_path):
    root = tmp_path / "sim"
    shutil.copytree(gen_fx.root, root)
    gone = L.depth_dir(root, "place", "2") / f"{L.frame_name(4)}.tiff"
    gone.unlink()
    (L.audio_path(root, "put_on", "1")).unlink()
    ann = L.annotation_path(root, "place")
    ann.write_text("\n".join(line for line in ann.read_text().splitlines() if not line.startswith("3,")) + "\n")
    with pytest.raises(AssertionError) as err:
        check_reference_walk(root)
    msg = str(err.value)
    assert str(gone) in msg and "put_on/1: no audio" in msg and "place/3: in episodes.jsonl, not found by the walk" in msg


def test_the_reference_logic_needs_start_which_the_released_files_lack(tmp_path):
    fx = make_real_fixture(tmp_path / "real", n_frames=3)
    with pytest.raises(KeyError, match="start"):
        reference_walk(fx.root)

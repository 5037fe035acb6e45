"""FailureDataset on the real-data path (a FAILURE-like fixture) and on generated-like data."""
import json
import math
import shutil
import warnings

import numpy as np
import pytest
import tifffile
import torch
from PIL import Image

import fino_sim.data
from fino_sim.config import CROP_BOX
from fino_sim.data import layout as L
from fino_sim.data import preprocess as P
from fino_sim.data.fixtures import OUTSIDE_CROP, make_generated_like_fixture, make_real_fixture
from fino_sim.data.preprocess import AugmentConfig, PreprocessConfig
from fino_sim.data.reader import (AnnotationRow, DatasetError, FailureDataset, SkippedBagsWarning, SplitConfig,
                                  parse_annotation, read_annotation, reference_split)

# The five label files released with FAILURE (FINO-Net repository, annotation.zip; MIT licence,
# copyright 2020 Arda Inceoglu), byte for byte: put_in ends with a blank line, the others without a newline.
REAL_LABEL_FILES = {
    "place": "name,label\n7,1\n8,1\n10,1\n11,1\n12,1\n14,1\n16,1\n20,1\n21,1\n23,1\n24,1\n25,1\n30,1\n31,1\n33,1\n34,1\n36,1\n38,1\n39,1\n45,1\n46,1\n47,1\n48,1\n27,1\n40,1\n41,1\n42,1\n5,1\n17,1\n18,1\n26,1\n44,1\n13,0\n15,0\n19,0\n22,0\n29,0\n3,0\n32,0\n35,0\n37,0\n4,0\n43,1\n49,0\n50,0\n6,0\n9,0",
    "pour": "name,label\n10,1\n11,1\n12,1\n13,1\n14,1\n15,1\n16,1\n20,1\n21,1\n22,1\n25,1\n26,1\n27,1\n29,1\n30,1\n33,1\n36,1\n37,1\n38,1\n39,1\n40,1\n42,1\n43,1\n44,1\n45,0\n47,1\n48,0\n49,1\n50,1\n51,1\n52,1\n55,1\n57,1\n59,1\n60,1\n61,1\n64,1\n65,1\n66,1\n67,1\n1,1\n2,0\n3,0\n4,0\n5,1\n6,1\n7,0\n8,0\n9,1\n17,0\n18,0\n19,0\n23,0\n24,0\n28,0\n31,0\n32,0\n34,0\n35,0\n41,0\n46,0\n53,0\n54,0\n56,0\n58,0\n62,0\n63,0",
    "push": "name,label\n4,1\n5,1\n6,1\n7,0\n8,1\n9,0\n10,0\n11,0\n12,1\n13,1\n14,1\n15,1\n16,1\n18,1\n19,0\n20,0\n21,1\n22,1\n23,1\n24,1\n25,0\n26,1\n27,1\n28,1\n29,1\n30,1\n31,0\n32,0\n33,1\n34,0\n35,0\n36,0",
    "put_in": "name,label\n1,1\n2,1\n3,1\n4,1\n6,1\n7,1\n10,1\n11,1\n12,1\n14,1\n16,1\n18,1\n19,1\n20,1\n21,1\n22,1\n24,1\n25,1\n26,1\n27,1\n31,1\n32,1\n33,1\n34,1\n35,1\n39,1\n47,1\n49,1\n51,1\n52,1\n55,1\n56,1\n57,1\n5,0\n8,0\n9,0\n13,0\n15,0\n17,0\n23,0\n29,0\n30,0\n36,0\n37,0\n38,0\n40,0\n41,0\n42,0\n43,0\n44,0\n45,0\n46,0\n48,0\n50,0\n53,0\n54,0\n\n",
    "put_on": "name,label\n1,0\n2,1\n3,1\n4,1\n5,0\n6,1\n7,1\n8,1\n9,0\n10,0\n11,0\n12,1\n13,0\n14,1\n15,1\n16,1\n17,1\n18,1\n19,1\n20,0\n21,1\n22,1\n23,1\n24,0\n25,0\n26,1\n27,1\n28,1\n29,1\n30,1\n31,0\n32,1\n33,1\n34,0\n35,1\n36,1\n37,0\n38,1\n39,1\n40,1\n41,1\n42,1\n43,1\n44,1\n45,1\n46,1\n47,0\n48,0\n49,0\n50,1",
}
# successes, failures per file (FAILURE README table)
REAL_COUNTS = {"place": (14, 33), "pour": (25, 42), "push": (12, 20), "put_in": (23, 33), "put_on": (15, 35)}


@pytest.fixture(scope="module")
def real_fx(tmp_path_factory):
    return make_real_fixture(tmp_path_factory.mktemp("real") / "FAILURE")


@pytest.fixture(scope="module")
def gen_fx(tmp_path_factory):
    return make_generated_like_fixture(tmp_path_factory.mktemp("gen") / "sim")


def quiet(*args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SkippedBagsWarning)
        return FailureDataset(*args, **kwargs)


def frame_ids(rgb: torch.Tensor) -> list[int]:
    """The frame index each fixture frame encodes at its crop's top-left pixel."""
    return [int(round(v)) // 10 for v in (rgb[:, 0, 0, 0] * 255).tolist()]


# ---- annotation files ----------------------------------------------------------------------------

def test_released_label_files_parse_with_their_counts(tmp_path):
    total = 0
    for action, text in REAL_LABEL_FILES.items():
        path = tmp_path / f"{action}_annotation.txt"
        path.write_text(text)
        rows = parse_annotation(path)
        labels = [r.label for r in rows]
        assert (labels.count(0), labels.count(1)) == REAL_COUNTS[action]
        assert all(r.start is None for r in rows)
        total += len(rows)
    assert total == 252


def test_both_annotation_forms_blank_lines_crlf_and_bom(tmp_path):
    p = tmp_path / "a.txt"
    p.write_bytes(b"\xef\xbb\xbfname,label,start\r\n3,1,2.5\r\n\r\n4,0,-1\r\n\r\n\r\n")
    assert parse_annotation(p) == [AnnotationRow("3", 1, 2.5, 2), AnnotationRow("4", 0, -1.0, 4)]
    p.write_text("name , label\n 7 , 0 \n")
    assert parse_annotation(p) == [AnnotationRow("7", 0, None, 2)]


def test_duplicate_rows_drop_the_bag_and_name_both_lines(tmp_path):
    p = tmp_path / "a.txt"
    p.write_text("name,label\n1,1\n2,0\n1,0\n")
    rows, errors = read_annotation(p)
    assert [r.name for r in rows] == ["2"]
    assert errors[0][0] == "1" and "lines 2, 4" in errors[0][1] and str(p) in errors[0][1]


# ---- the real-data path --------------------------------------------------------------------------

def test_real_fixture_loads_and_reports_the_bag_without_audio(real_fx):
    with pytest.warns(SkippedBagsWarning, match=r"pour/12: missing audio file .*audio/pour/12\.wav"):
        ds = FailureDataset(real_fx.root, split="all")
    assert not ds.generated and ds.tasks == ("push", "pour")
    assert [(t, b) for t, b, _ in ds.skipped] == [("pour", "12")]
    assert str(L.audio_path(real_fx.root, "pour", "12")) in ds.skipped[0][2]
    assert sorted(r.key for r in ds.episodes) == sorted(f"{e.task}/{e.bag}" for e in real_fx.episodes if e.has_audio)
    item = ds[0]
    assert item["rgb"].shape == (8, 3, 224, 224) and item["rgb"].dtype == torch.float32
    assert item["depth"].shape == (8, 1, 224, 224) and item["depth"].dtype == torch.float32
    assert item["audio"].shape == (20, 3500) and item["audio"].dtype == torch.float32
    assert item["label"].dtype == torch.long and int(item["label"]) == ds.episodes[0].label
    assert (item["task"], item["bag"]) == (ds.episodes[0].task, ds.episodes[0].bag)
    assert 0.0 <= float(item["rgb"].min()) and float(item["rgb"].max()) <= 1.0


def test_real_bag_without_audio_is_kept_when_audio_is_not_required(real_fx):
    with warnings.catch_warnings():
        warnings.simplefilter("error", SkippedBagsWarning)
        ds = FailureDataset(real_fx.root, modalities=("rgb", "depth"), split="all")
    assert len(ds) == len(real_fx.episodes) and set(ds[0]) == {"rgb", "depth", "label", "frames", "task", "bag"}
    paper_set = quiet(real_fx.root, modalities=("rgb",), require=("rgb", "depth", "audio"), split="all")
    assert len(paper_set) == len(real_fx.episodes) - 1


def test_real_frames_are_cropped_to_the_table_box_and_skip_occluded_frames(real_fx):
    ds = quiet(real_fx.root, split="all")
    for i, rec in enumerate(ds.episodes):
        item = ds[i]
        frames = item["frames"].tolist()
        assert frame_ids(item["rgb"]) == frames
        ep = real_fx.episode(rec.task, rec.bag)
        visible = [j for j in range(ep.n_frames) if j not in ep.occluded]
        first, _, last = np.array_split(visible, 3)
        assert set(frames[:4]) <= set(first) and set(frames[4:]) <= set(last)
        blue = torch.tensor(OUTSIDE_CROP, dtype=torch.float32) / 255
        assert not (item["rgb"] == blue[None, :, None, None]).all(dim=1).any()
        png = np.asarray(Image.open(rec.rgb[frames[0]]))
        left, top, right, bottom = CROP_BOX
        expected = png[top:bottom, left:right].astype(np.float32) / 255
        assert torch.equal(item["rgb"][0], torch.from_numpy(expected.transpose(2, 0, 1)))


def test_depth_is_scaled_by_each_frames_maximum(real_fx):
    ds = quiet(real_fx.root, split="all", modalities=("depth",))
    item, rec = ds[0], ds.episodes[0]
    assert torch.allclose(item["depth"].amax(dim=(1, 2, 3)), torch.full((8,), 255.0))
    raw = tifffile.imread(rec.depth[int(item["frames"][0])])
    left, top, right, bottom = CROP_BOX
    crop = raw[top:bottom, left:right].astype(np.float32)
    assert torch.allclose(item["depth"][0, 0], torch.from_numpy(crop / crop.max() * 255))
    unit = quiet(real_fx.root, split="all", modalities=("depth",), preprocess=PreprocessConfig(depth_max=1.0))
    assert math.isclose(float(unit[0]["depth"].max()), 1.0)


def test_mfcc_is_the_reference_librosa_call_padded_or_clipped(real_fx):
    import librosa
    import soundfile as sf

    ds = quiet(real_fx.root, split="all", modalities=("audio",))
    samples, sr = sf.read(str(ds.episodes[0].audio), dtype="int16")
    ref = librosa.feature.mfcc(y=samples.astype(np.float32), sr=16000)
    n = ref.shape[1]
    assert n == 1 + len(samples) // 512
    audio = ds[0]["audio"].numpy()
    np.testing.assert_array_equal(audio[:, :n], ref)
    assert not audio[:, n:].any()
    clipped = quiet(real_fx.root, split="all", modalities=("audio",), preprocess=PreprocessConfig(n_windows=10))
    np.testing.assert_array_equal(clipped[0]["audio"].numpy(), ref[:, :10])


def test_annotations_folder_of_released_file_names(real_fx, tmp_path):
    for task in ("push", "pour"):
        shutil.copy(L.annotation_path(real_fx.root, task), tmp_path / f"{task}_annotation.txt")
    ds = quiet(real_fx.root, split="all", modalities=("rgb",), annotations=tmp_path)
    assert len(ds) == len(real_fx.episodes)


def test_real_scale_index_of_all_252_released_bags(tmp_path):
    """Every released row indexed, split 70/30 per action and label (index only: placeholder frames)."""
    ann = tmp_path / "labels"
    ann.mkdir()
    for action, text in REAL_LABEL_FILES.items():
        (ann / f"{action}_annotation.txt").write_text(text)
        for row in parse_annotation(ann / f"{action}_annotation.txt"):
            bag = L.rgb_dir(tmp_path / "d", action, row.name)
            bag.mkdir(parents=True)
            for i in range(3):
                (bag / f"{L.frame_name(i)}.png").write_bytes(b"x")
                (bag / f"{L.frame_name(i)}.txt").write_text(f"{i / 10}")
    kw = dict(modalities=("rgb",), annotations=ann, preprocess=PreprocessConfig(depth_threshold=None))
    everything = FailureDataset(tmp_path / "d", split="all", **kw)
    assert len(everything) == 252
    parts = {s: FailureDataset(tmp_path / "d", split=s, **kw) for s in ("train", "val", "test")}
    keys = {s: {r.key for r in d.episodes} for s, d in parts.items()}
    assert sum(map(len, keys.values())) == 252 and len(set.union(*keys.values())) == 252
    for action, (n0, n1) in REAL_COUNTS.items():
        for label, n in ((0, n0), (1, n1)):
            n_test = sum(1 for r in parts["test"].episodes if (r.task, r.label) == (action, label))
            assert n_test == math.floor(0.3 * n + 0.5)


# ---- generated data ------------------------------------------------------------------------------

def test_generated_frames_come_from_the_recorded_phases_and_are_not_cropped(gen_fx):
    ds = FailureDataset(gen_fx.root, split="all")
    assert ds.generated and ds.info["schema_version"] == L.SCHEMA_VERSION and len(ds) == len(gen_fx.episodes)
    for i, rec in enumerate(ds.episodes):
        ep = gen_fx.episode(rec.task, rec.bag)
        item = ds[i]
        frames = item["frames"].tolist()
        assert frame_ids(item["rgb"]) == frames
        if ep.phases is None:
            assert rec.phase_source == "depth"
            visible = [j for j in range(ep.n_frames) if j not in ep.occluded]
            first, _, last = np.array_split(visible, 3)
        else:
            assert rec.phase_source == "recorded"
            first, last = (P.frames_in(rec.timestamps, ep.phases[k]) for k in ("approach", "retreat"))
            assert list(first) == [0, 1, 2, 3, 4, 5] and list(last) == [13, 14, 15]
        assert set(frames[:4]) <= set(first) and set(frames[4:]) <= set(last)
        png = np.asarray(Image.open(rec.rgb[frames[5]])).astype(np.float32) / 255
        assert torch.equal(item["rgb"][5], torch.from_numpy(png.transpose(2, 0, 1)))


def test_recorded_phases_can_be_ignored(gen_fx):
    ds = FailureDataset(gen_fx.root, split="all", preprocess=PreprocessConfig(use_recorded_phases=False))
    assert {r.phase_source for r in ds.episodes} == {"depth"}
    for i in range(len(ds)):
        assert not {1, 2} & set(ds[i]["frames"].tolist())     # the occluded frames are filtered


def test_same_seed_same_sample_other_seed_or_epoch_other_frames(gen_fx):
    a, b = FailureDataset(gen_fx.root, split="all", seed=3), FailureDataset(gen_fx.root, split="all", seed=3)
    for i in range(len(a)):
        x, y = a[i], b[i]
        assert all(torch.equal(x[k], y[k]) for k in ("rgb", "depth", "audio", "frames"))
    draws = lambda ds: [tuple(ds[i]["frames"].tolist()) for i in range(len(ds))]
    a = FailureDataset(gen_fx.root, split="all", seed=3, modalities=("depth",))
    base = draws(a)
    assert draws(FailureDataset(gen_fx.root, split="all", seed=4, modalities=("depth",))) != base
    a.set_epoch(1)
    assert draws(a) != base
    a.set_epoch(0)
    assert draws(a) == base


def test_a_bags_draw_does_not_depend_on_the_split_or_tasks_selected(gen_fx):
    whole = FailureDataset(gen_fx.root, split="all", seed=5)
    one = FailureDataset(gen_fx.root, split="test", tasks="put_on", seed=5)
    rec = one.episodes[0]
    j = [r.key for r in whole.episodes].index(rec.key)
    assert torch.equal(one[0]["frames"], whole[j]["frames"])


def test_augmentation_is_seeded_and_consistent_across_rgb_and_depth(gen_fx):
    plain = FailureDataset(gen_fx.root, split="all", modalities=("rgb", "depth"))[0]
    flip_only = FailureDataset(gen_fx.root, split="all", modalities=("rgb", "depth"),
                               augment=AugmentConfig(jitter_p=0.0, flip_p=1.0))[0]
    assert torch.equal(flip_only["rgb"], plain["rgb"].flip(-1)) and torch.equal(flip_only["depth"], plain["depth"].flip(-1))
    vertical = FailureDataset(gen_fx.root, split="all", modalities=("rgb", "depth"),
                              augment=AugmentConfig(jitter_p=0.0, flip_p=1.0, flip="vertical"))[0]
    assert torch.equal(vertical["depth"], plain["depth"].flip(-2))
    both = lambda: FailureDataset(gen_fx.root, split="all", modalities=("rgb", "depth"),
                                  augment=AugmentConfig(jitter_p=1.0, flip_p=1.0))[0]
    x, y = both(), both()
    assert torch.equal(x["rgb"], y["rgb"]) and torch.equal(x["depth"], plain["depth"].flip(-1))
    assert not torch.equal(x["rgb"], plain["rgb"].flip(-1)) and 0 <= float(x["rgb"].min()) <= float(x["rgb"].max()) <= 1
    none = FailureDataset(gen_fx.root, split="all", modalities=("rgb",), augment=AugmentConfig(jitter_p=0.0, flip_p=0.0))[0]
    assert torch.equal(none["rgb"], plain["rgb"])


def test_augmentation_probabilities_are_the_papers():
    rng = np.random.default_rng(0)
    draws = [P.draw_augment(AugmentConfig(), rng) for _ in range(4000)]
    assert abs(np.mean([d.jitter is not None for d in draws]) - 0.2) < 0.03
    assert abs(np.mean([d.flip for d in draws]) - 0.5) < 0.03


def test_color_jitter_same_change_for_every_frame():
    frames = np.repeat(np.random.default_rng(1).random((1, 8, 8, 3), dtype=np.float32), 4, axis=0)
    out = P.color_jitter(frames, (1.3, 0.8, 1.2, 0.05))
    assert not np.allclose(out, frames) and all(np.array_equal(out[0], o) for o in out)
    np.testing.assert_allclose(P.color_jitter(frames, (1.0, 1.0, 1.0, 0.0)), frames, atol=1e-6)


def test_dataloader_batches(gen_fx):
    loader = torch.utils.data.DataLoader(FailureDataset(gen_fx.root, split="all"), batch_size=3)
    batch = next(iter(loader))
    assert batch["rgb"].shape == (3, 8, 3, 224, 224) and batch["audio"].shape == (3, 20, 3500)
    assert batch["label"].shape == (3,) and len(batch["task"]) == 3


def test_low_resolution_generated_frames_are_resized(tmp_path):
    fx = make_generated_like_fixture(tmp_path / "sim", n_frames=16)
    for png in (fx.root / L.RGB_DIR).rglob("*.png"):
        Image.open(png).resize((64, 64)).save(png)
    for tif in (fx.root / L.DEPTH_DIR).rglob("*.tiff"):
        tifffile.imwrite(tif, tifffile.imread(tif)[:64, :64])
    item = FailureDataset(fx.root, split="all")[0]
    assert item["rgb"].shape == (8, 3, 224, 224) and item["depth"].shape == (8, 1, 224, 224)
    native = FailureDataset(fx.root, split="all", preprocess=PreprocessConfig(image_size=None))[0]
    assert native["rgb"].shape == (8, 3, 64, 64)


# ---- split ---------------------------------------------------------------------------------------

def rows(n0, n1):
    return [AnnotationRow(str(i), int(i >= n0), None, i + 2) for i in range(n0 + n1)]


def test_reference_split_per_label_70_30_with_validation_from_train():
    split = reference_split(rows(14, 33))
    for label, n, n_test, n_val in ((0, 14, 4, 2), (1, 33, 10, 3)):
        got = [split[str(i)] for i in range(47) if int(i >= 14) == label]
        assert (got.count("test"), got.count("val"), got.count("train")) == (n_test, n_val, n - n_test - n_val)
    assert reference_split(list(reversed(rows(14, 33)))) == split                  # row order does not matter
    assert reference_split(rows(14, 33), SplitConfig(seed=7)) != split
    no_val = reference_split(rows(14, 33), SplitConfig(val_fraction=0.0))
    assert "val" not in no_val.values() and [k for k, v in no_val.items() if v == "test"] == [k for k, v in split.items() if v == "test"]


def test_linked_bags_share_a_split():
    links = {str(i): str(i + 20) for i in range(10)}
    split = reference_split(rows(14, 33), links=links)
    assert all(split[a] == split[b] for a, b in links.items())


def test_dataset_splits_are_disjoint_and_cover_everything(gen_fx, real_fx):
    for root in (gen_fx.root, real_fx.root):
        keys = {s: {r.key for r in quiet(root, split=s, modalities=("rgb",)).episodes} for s in ("train", "val", "test", "all")}
        assert keys["train"] | keys["val"] | keys["test"] == keys["all"]
        assert not (keys["train"] & keys["test"]) and not (keys["val"] & (keys["train"] | keys["test"]))
    split = {r.key: r.split for r in FailureDataset(gen_fx.root, split="all").episodes}
    assert split["put_on/4"] == split["put_on/2"]                                    # twin link
    with_audio = {r.key: r.split for r in quiet(real_fx.root, split="all").episodes}
    without = {r.key: r.split for r in quiet(real_fx.root, split="all", modalities=("rgb",)).episodes}
    assert all(without[k] == v for k, v in with_audio.items())


# ---- arguments and load-time errors --------------------------------------------------------------

@pytest.mark.parametrize("make", [
    lambda: PreprocessConfig(n_first=0), lambda: PreprocessConfig(crop_box=(0, 0, 700, 100)),
    lambda: PreprocessConfig(n_windows=0), lambda: PreprocessConfig(depth_max=0),
    lambda: PreprocessConfig(depth_threshold=float("nan")), lambda: AugmentConfig(flip_p=1.5),
    lambda: AugmentConfig(flip="diagonal"), lambda: AugmentConfig(hue=0.9), lambda: SplitConfig(test_fraction=1.0),
    lambda: SplitConfig(seed=-1),
])
def test_bad_configs_raise(make):
    with pytest.raises(ValueError):
        make()


@pytest.mark.parametrize("kwargs, match", [
    (dict(split="dev"), "split"), (dict(tasks=["lift"]), "task"), (dict(modalities=["smell"]), "modality"),
    (dict(on_error="ignore"), "on_error"), (dict(seed=-2), "seed"), (dict(check="all"), "check"),
    (dict(preprocess={"n_first": 2}), "PreprocessConfig"),
])
def test_bad_arguments_raise(gen_fx, kwargs, match):
    with pytest.raises(ValueError, match=match):
        FailureDataset(gen_fx.root, **kwargs)


def test_task_selection(gen_fx, tmp_path):
    assert {r.task for r in FailureDataset(gen_fx.root, tasks="place", split="all").episodes} == {"place"}
    with pytest.raises(DatasetError, match=str(gen_fx.root / L.RGB_DIR / "push")):
        FailureDataset(gen_fx.root, tasks=("push",))
    with pytest.raises(DatasetError, match=str(tmp_path / "nowhere")):
        FailureDataset(tmp_path / "nowhere")


def test_load_time_error_names_the_file_or_is_skipped(gen_fx, tmp_path):
    root = tmp_path / "sim"
    shutil.copytree(gen_fx.root, root)
    bad = L.depth_dir(root, "put_on", "3") / f"{L.frame_name(7)}.tiff"   # put_on/3 uses the depth filter
    bad.write_bytes(b"not a tiff at all")
    ds = FailureDataset(root, split="all")
    i = [r.key for r in ds.episodes].index("put_on/3")
    with pytest.raises(DatasetError, match=str(bad)):
        ds[i]
    skipping = FailureDataset(root, split="all", on_error="skip")
    with pytest.warns(SkippedBagsWarning, match="put_on/3"):
        item = skipping[i]
    assert item["bag"] != "3" and [(t, b) for t, b, _ in skipping.skipped] == [("put_on", "3")]
    assert str(bad) in skipping.skipped[0][2]


def test_generated_episode_recorded_without_audio_is_a_reported_skip(gen_fx, tmp_path):
    root = tmp_path / "sim"
    shutil.copytree(gen_fx.root, root)
    L.audio_path(root, "place", "2").unlink()
    lines = [json.loads(x) for x in (root / L.EPISODES_FILE).read_text().splitlines()]
    for rec in lines:
        if (rec["task"], rec["bag"]) == ("place", 2):
            rec["audio"] = None
    (root / L.EPISODES_FILE).write_text("\n".join(map(json.dumps, lines)) + "\n")
    with pytest.warns(SkippedBagsWarning, match="records no audio for place/2"):
        ds = FailureDataset(root, split="all")
    assert [(t, b) for t, b, _ in ds.skipped] == [("place", "2")] and len(ds) == len(gen_fx.episodes) - 1
    with pytest.raises(DatasetError, match=str(L.audio_path(root, "place", "2"))):
        FailureDataset(root, split="all", missing_audio="error")


def test_public_names():
    assert fino_sim.data.FailureDataset is FailureDataset
    assert PreprocessConfig.reference() == PreprocessConfig() and PreprocessConfig().crop_box == CROP_BOX
    assert issubclass(DatasetError, ValueError)

"""Every path and file name of a dataset, in the FAILURE dataset's layout (one module, constants only).

    <root>/imgs_awb/<action>/<bag>/<frame>.png     RGB frame
    <root>/imgs_awb/<action>/<bag>/<frame>.txt     the frame's timestamp in seconds
    <root>/imgs_awb/<action>/annotation.txt        name,label,start  (name <bag>_<seed>; start = onset s, -1 on success)
    <root>/depth_imgs/<action>/<bag>/<frame>.tiff  uint16 depth in mm, same base name as the RGB frame
    <root>/audio/<action>/<bag>.wav                16 kHz mono 16-bit PCM
    <root>/arm_imgs/<action>/<bag>/<frame>.png     only with --arm-camera
    <root>/meta/<action>/<bag>.json                full per-episode record (events, audio events, ...)
    <root>/dataset.json                            schema/generator version, config, counts
    <root>/episodes.jsonl                          one line per episode
"""
from pathlib import Path

from ..sensors import SAMPLE_RATE as SAMPLE_RATE  # the WAVs' rate is the microphone's
from ..tasks import REGISTRY

RGB_DIR = "imgs_awb"
DEPTH_DIR = "depth_imgs"
AUDIO_DIR = "audio"
ARM_DIR = "arm_imgs"
META_DIR = "meta"
STAGING_DIR = ".staging"
ANNOTATION_FILE = "annotation.txt"
DATASET_FILE = "dataset.json"
EPISODES_FILE = "episodes.jsonl"
SCHEMA_VERSION = 1

RGB_EXT = ".png"
STAMP_EXT = ".txt"
DEPTH_EXT = ".tiff"
AUDIO_EXT = ".wav"
META_EXT = ".json"

#: Action folder names, as in FAILURE.
ACTIONS = tuple(REGISTRY)  # the registered task names, in registration order


def frame_name(i: int) -> str:
    """Zero-padded so that frames sort correctly as strings."""
    return f"{i:06d}"


def rgb_dir(root, action, bag) -> Path:
    return Path(root) / RGB_DIR / action / str(bag)


def depth_dir(root, action, bag) -> Path:
    return Path(root) / DEPTH_DIR / action / str(bag)


def arm_dir(root, action, bag) -> Path:
    return Path(root) / ARM_DIR / action / str(bag)


def audio_path(root, action, bag) -> Path:
    return Path(root) / AUDIO_DIR / action / f"{bag}{AUDIO_EXT}"


def meta_path(root, action, bag) -> Path:
    return Path(root) / META_DIR / action / f"{bag}{META_EXT}"


def annotation_path(root, action) -> Path:
    return Path(root) / RGB_DIR / action / ANNOTATION_FILE

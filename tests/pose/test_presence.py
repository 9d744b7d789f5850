"""The check that an image holds the category (mirrors uns_pose/pose/presence.py)."""

import cv2
import numpy as np
import pytest

from uns_pose.data.co3d import read_video
from uns_pose.data.images import read_rgb
from uns_pose.data.labels import read_sample_labels
from uns_pose.geometry.crop import crop_around_mask
from uns_pose.pose.config import PresenceConfig
from uns_pose.pose.presence import AppearanceBank, AppearanceEmbedder, PresenceCheck, build_appearance_bank, grown_mask, nearest_similarity

CONFIG = PresenceConfig(frames_per_video=6, neighbours=5)


@pytest.fixture(scope="module")
def embedder():
    return AppearanceEmbedder()


@pytest.fixture(scope="module")
def car_bank(sample_root, embedder):
    videos = [read_video(sample_root, "car", f"car_00{i}") for i in range(4)]
    return build_appearance_bank(videos, embedder, CONFIG, crop_margin=1.2, progress=False)


def _label_crop(label, size: int = 224) -> np.ndarray:
    image = read_rgb(label.image_path)
    mask = (cv2.imread(str(label.mask_path), cv2.IMREAD_GRAYSCALE) > 127).astype(np.float32)
    return crop_around_mask(image, mask, label.K, size, 1.2)[0]


def test_embeddings_are_unit_and_depend_on_the_crop_alone(embedder):
    rng = np.random.default_rng(0)
    crops = rng.integers(0, 256, (3, 224, 224, 3), dtype=np.uint8)
    out = embedder(crops)
    assert out.shape == (3, 1280) and out.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1, atol=1e-5)
    np.testing.assert_allclose(embedder(crops[1:2]), out[1:2], atol=1e-5)  # batch-independent


def test_similarity_averages_the_nearest_frames_and_honours_exclusions():
    bank = AppearanceBank(embeddings=np.eye(4, dtype=np.float32), sequences=("a", "a", "b", "b"), threshold=0.5, present=(),
                          absent=(), auroc=1.0, config=PresenceConfig(neighbours=2))
    query = np.array([[0.8, 0.6, 0.0, 0.0]], np.float32)
    np.testing.assert_allclose(bank.similarity(query), [0.7])  # (0.8 + 0.6) / 2
    exclude = np.array([[True, False, False, False]])
    np.testing.assert_allclose(nearest_similarity(query, bank.embeddings, 2, exclude), [0.3])  # (0.6 + 0) / 2


def test_the_bank_is_calibrated_label_free_and_round_trips(car_bank):
    assert len(car_bank.sequences) == 4 * CONFIG.frames_per_video and len(set(car_bank.sequences)) == 4
    # Another video's car looks more like the bank than the same frames with the car blurred away.
    assert np.median(car_bank.present) > np.median(car_bank.absent) and car_bank.auroc > 0.9
    assert min(car_bank.absent) < car_bank.threshold <= max(max(car_bank.absent), min(car_bank.present)) + 1e-9
    again = AppearanceBank.from_payload(car_bank.to_payload())
    assert again.config == CONFIG and again.sequences == car_bank.sequences and again.threshold == car_bank.threshold
    np.testing.assert_array_equal(again.embeddings, car_bank.embeddings)  # calibrated on the float16 values it stores


def test_photographed_cars_pass_and_chairs_and_mugs_do_not(sample_root, embedder):
    """The behaviour the check exists for, with its defaults, on the sample's wild images cropped
    about their objects: the car model's bank (all 12 car videos) keeps the cars it has never seen
    and calls most chairs and mugs empty."""
    videos = [read_video(sample_root, "car", f"car_{i:03d}") for i in range(12)]
    bank = build_appearance_bank(videos, embedder, PresenceConfig(), crop_margin=1.2, progress=False)
    wild = {c: read_sample_labels(sample_root / "labels", c)[1] for c in ("car", "chair", "mug")}
    similarity = {c: bank.similarity(embedder(np.stack([_label_crop(w) for w in labels]))) for c, labels in wild.items()}
    assert (similarity["car"] >= bank.threshold).mean() >= 0.95, (bank.threshold, similarity["car"])
    others = np.concatenate([similarity["chair"], similarity["mug"]])
    assert (others < bank.threshold).mean() >= 0.8, (bank.threshold, others)
    # PresenceCheck crops about a box as the pose model's crops are.
    car = wild["car"][0]
    mask = cv2.imread(str(car.mask_path), cv2.IMREAD_GRAYSCALE) > 127
    ys, xs = np.nonzero(mask)
    box = (float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1))
    checked = PresenceCheck(bank, embedder, crop_margin=1.2).similarity([read_rgb(car.image_path)], [car.K], [box])
    np.testing.assert_allclose(checked, similarity["car"][:1], atol=0.02)


def test_one_video_gives_no_bank(sample_root, embedder):
    assert build_appearance_bank([read_video(sample_root, "car", "car_000")], embedder, CONFIG, 1.2, progress=False) is None


def test_the_removed_mask_grows_by_a_fraction_of_the_object():
    mask = np.zeros((100, 100), np.float32)
    mask[40:60, 30:70] = 1.0  # a 40 px wide box
    grown = grown_mask(mask, 0.1)  # 4 px
    assert grown.dtype == np.uint8 and set(np.unique(grown)) == {0, 255}
    rows, cols = np.nonzero(grown)
    assert (rows.min(), rows.max(), cols.min(), cols.max()) == (36, 63, 26, 73)
    np.testing.assert_array_equal(grown_mask(mask, 0.0), (mask > 0).astype(np.uint8) * 255)

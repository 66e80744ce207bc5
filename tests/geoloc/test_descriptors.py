import numpy as np
import pytest

from geoloc.descriptors import (
    KINDS,
    describe_image,
    gabor_bank,
    gist,
    lab_histogram,
    line_histogram,
    texton_histogram,
    tiny_image,
)


def grating(angle_deg: float, freq: float = 0.1, n: int = 256) -> np.ndarray:
    y, x = np.mgrid[0:n, 0:n]
    th = np.radians(angle_deg)
    g = 127 + 100 * np.sin(2 * np.pi * freq * (x * np.cos(th) + y * np.sin(th)))
    return np.dstack([g.astype(np.uint8)] * 3)


@pytest.mark.parametrize("o", range(8))
def test_gist_of_rotated_grating_peaks_at_its_orientation(o):
    v = gist(grating(22.5 * o)).reshape(3, 4, 8, 16)  # channel, scale, orientation, cell
    energy = v.mean(axis=(0, 3))
    scale, orient = np.unravel_index(np.argmax(energy), energy.shape)
    assert orient == o
    # f = 0.1 cycles/px lies nearest the third scale's centre (0.3 / 1.85^2 = 0.088)
    assert scale == 2
    # and the peak is clear: at least 3x the orientation two steps away
    assert energy[scale, o] > 3 * energy[scale, (o + 2) % 8]


def test_gist_dims_grid_and_spatial_layout():
    img = grating(0.0)
    assert gist(img).shape == (KINDS["gist"]["dims"],)
    assert gist(img, grid=5).shape == (KINDS["gist_5x5"]["dims"],)
    # texture only in the left half: the left cells carry the energy
    half = img.copy()
    half[:, 128:] = 127
    v = gist(half).reshape(3, 4, 8, 4, 4)[0, 2, 0]
    assert v[:, :2].mean() > 5 * v[:, 2:].mean()


def test_gabor_bank_crops_coarse_scales():
    sizes = [s.size for s in gabor_bank(256, 4, 8, 4)]
    assert sizes[0] == 256 and sizes == sorted(sizes, reverse=True) and sizes[-1] < 100


def test_tiny_lab_texton_lines():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
    t = tiny_image(img)
    assert t.shape == (768,) and abs(t.mean()) < 1e-5 and abs(np.linalg.norm(t) - 1) < 1e-4
    h = lab_histogram(img)
    assert h.shape == (784,) and abs(h.sum() - 1) < 1e-5
    red = np.zeros((50, 50, 3), np.uint8)
    red[..., 0] = 255
    assert lab_histogram(red).max() == pytest.approx(1.0)
    tx = texton_histogram(img)
    assert tx.shape == (512,) and abs(tx.sum() - 1) < 1e-5
    # horizontal bars: the line histogram's mass sits in the 0-degree orientation bins
    bars = np.full((200, 200, 3), 30, np.uint8)
    for yy in range(20, 200, 40):
        bars[yy:yy + 12, 10:190] = 220
    lh = line_histogram(bars).reshape(8, 6)
    assert abs(lh.sum() - 1) < 1e-5
    assert lh[0].sum() + lh[7].sum() > 0.8


def test_describe_image_all_kinds_and_unknown_kind():
    img = np.random.default_rng(1).integers(0, 255, (90, 200, 3), dtype=np.uint8)
    out = describe_image(img, tuple(KINDS))
    for k, v in out.items():
        assert v.dtype == np.float32 and v.shape == (KINDS[k]["dims"],) and np.isfinite(v).all()
    with pytest.raises(ValueError, match="unknown descriptor"):
        describe_image(img, ("sift",))


def test_missing_kinds_plans_the_describe_work():
    from geoloc.descriptors import missing_kinds

    done = {1: {"gist", "tiny"}, 2: {"gist", "tiny", "lab"}}
    todo = missing_kinds([3, 1, 2, 4], done, ("gist", "tiny", "lab"), failed=[4])
    assert todo == [(3, ("gist", "tiny", "lab")), (1, ("lab",))]
    assert missing_kinds([4], {}, ("lab",)) == [(4, ("lab",))]  # a retry leaves `failed` empty

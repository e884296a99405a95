"""Camera: real PNGs of about the asked size, deterministic, showing the scene."""

import hashlib
import io

import pytest
from PIL import Image

from testbed.model.camera import Picture, take_picture


@pytest.mark.parametrize("size_kb", [8, 48, 200])
def test_size_within_ten_percent_and_a_valid_png(size_kb):
    pic = take_picture("t1", 3, "u1", size_kb, seed=0)
    assert abs(pic.size - size_kb * 1000) <= 0.1 * size_kb * 1000
    with Image.open(io.BytesIO(pic.data)) as img:
        assert img.format == "PNG"
        img.load()  # decodes every pixel: the file is complete and well-formed
        assert img.mode == "RGB"
    assert pic.sha256 == hashlib.sha256(pic.data).hexdigest()
    assert pic.verify()


def test_metadata_travels_with_the_picture():
    pic = take_picture("bridge", 7, "u2", 8, seed=1)
    assert (pic.target, pic.taken_step, pic.taken_by) == ("bridge", 7, "u2")
    with pytest.raises(AttributeError):
        pic.target = "other"  # frozen


def test_deterministic_for_the_same_inputs():
    a = take_picture("t1", 3, "u1", 48, seed=5)
    b = take_picture("t1", 3, "u1", 48, seed=5)
    assert a == b and a.data == b.data


@pytest.mark.parametrize("change", [("t2", 3, "u1", 5), ("t1", 4, "u1", 5), ("t1", 3, "u2", 5), ("t1", 3, "u1", 6)])
def test_any_input_changes_the_picture(change):
    assert take_picture(*change[:3], 48, seed=change[3]).sha256 != take_picture("t1", 3, "u1", 48, seed=5).sha256


def _header_pixels(pic: Picture) -> bytes:
    with Image.open(io.BytesIO(pic.data)) as img:
        return img.crop((0, 0, img.width, 30)).tobytes()


def test_the_pixels_show_the_labels():
    # The labelled header depends on the target name and UAV (text is drawn), not on noise.
    a, b = take_picture("t1", 3, "u1", 8, 0), take_picture("t9", 3, "u1", 8, 0)
    c = take_picture("t1", 3, "u7", 8, 0)
    assert _header_pixels(a) != _header_pixels(b)
    assert _header_pixels(a) != _header_pixels(c)
    with Image.open(io.BytesIO(a.data)) as img:
        text_area = img.crop((0, 0, 40, 12)).convert("L")
        assert max(text_area.tobytes()) > 200  # white text on the dark background


def test_too_small_a_size_is_refused():
    with pytest.raises(ValueError):
        take_picture("t1", 0, "u1", 0.5, 0)

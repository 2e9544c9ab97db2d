"""Reading images: reduced-scale JPEG decoding and clear errors."""

import warnings

import cv2
import numpy as np
import pytest

from yolopc.data.imageio import ImageReadError, jpeg_size, read_image, read_image_at_least


def gradient(width: int, height: int) -> np.ndarray:
    x = np.linspace(0, 255, width, dtype=np.float32)[None, :, None]
    y = np.linspace(0, 255, height, dtype=np.float32)[:, None, None]
    return np.broadcast_to((x + y) / 2, (height, width, 3)).astype(np.uint8)


def test_a_large_jpeg_is_decoded_at_the_smallest_scale_that_keeps_the_side(tmp_path):
    path = tmp_path / "photo.jpg"
    cv2.imwrite(str(path), gradient(1280, 960), [cv2.IMWRITE_JPEG_QUALITY, 95])
    assert jpeg_size(path.read_bytes()) == (1280, 960)
    for side, shape in ((320, (240, 320, 3)), (321, (480, 640, 3)), (640, (480, 640, 3)),
                        (641, (960, 1280, 3)), (160, (120, 160, 3)), (100, (120, 160, 3))):
        image, size = read_image_at_least(path, side)
        assert image.shape == shape and size == (1280, 960), side
    # the reduced decode averages like an area resize of the full image
    image, _ = read_image_at_least(path, 320)
    area = cv2.resize(read_image(path), (320, 240), interpolation=cv2.INTER_AREA)
    assert np.abs(image.astype(int) - area.astype(int)).mean() < 1.5


def test_the_size_of_a_huge_jpeg_comes_from_its_header_alone():
    # a 20000 x 10000 frame header (200 MP, over Pillow's decompression-bomb limit) on a tiny
    # stream: the size is read, nothing decoded, nothing raised or warned
    ok, encoded = cv2.imencode(".jpg", gradient(16, 16))
    data = bytearray(encoded.tobytes())
    sof = data.find(b"\xff\xc0")
    data[sof + 5:sof + 9] = (10000).to_bytes(2, "big") + (20000).to_bytes(2, "big")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert jpeg_size(bytes(data)) == (20000, 10000)
    assert jpeg_size(b"\xff\xd8\xff\xda no frame header before the scan") is None


def test_other_images_are_read_whole_and_bad_ones_named(tmp_path):
    png = tmp_path / "photo.jpg"  # a PNG under a JPEG name: read by its content
    cv2.imwrite(str(tmp_path / "p.png"), gradient(800, 600))
    png.write_bytes((tmp_path / "p.png").read_bytes())
    assert jpeg_size(png.read_bytes()) is None
    image, size = read_image_at_least(png, 100)
    assert image.shape == (600, 800, 3) and size == (800, 600)
    broken = tmp_path / "broken.jpg"
    broken.write_bytes(b"\xff\xd8\xff\xe0 not really a jpeg")
    with pytest.raises(ImageReadError, match="broken.jpg: not a readable image"):
        read_image_at_least(broken, 100)
    with pytest.raises(ImageReadError, match="missing.jpg: cannot read"):
        read_image_at_least(tmp_path / "missing.jpg", 100)


def test_a_turned_photo_keeps_the_size_of_its_whole_decode(tmp_path):
    # a phone photo stored landscape with EXIF orientation 6 (turn 90 degrees): OpenCV turns
    # it on decoding, so the reported size must be the turned one
    from PIL import Image

    path = tmp_path / "phone.jpg"
    exif = Image.Exif()
    exif[0x0112] = 6
    Image.fromarray(gradient(1280, 960)).save(path, quality=95, exif=exif)
    whole = read_image(path)
    assert whole.shape[:2] == (1280, 960)
    image, size = read_image_at_least(path, 320)
    assert image.shape[:2] == (320, 240) and size == (960, 1280)

"""Check msg_adapters.image: Image and CameraInfo ↔ numpy round trips on the real classes."""
import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo, Image

from msg_adapters import image as imgad, time as tm
from prb_estimator.core.vision.camera import PinholeCamera

RNG = np.random.default_rng(7)
SHAPES = {
    'mono8': (5, 7),
    'mono16': (5, 7),
    'bgr8': (5, 7, 3),
    'rgb8': (5, 7, 3),
    'bgra8': (4, 6, 4),
    'rgba8': (4, 6, 4),
}


def rand(enc):
    dt = np.uint16 if enc == 'mono16' else np.uint8
    return RNG.integers(0, np.iinfo(dt).max, SHAPES[enc], endpoint=True).astype(dt)


@pytest.mark.parametrize('enc', sorted(SHAPES))
@pytest.mark.parametrize('pad', [0, 13])
def test_round_trip_with_row_padding(enc, pad):
    a = rand(enc)
    row = a.shape[1] * a.itemsize * (a.shape[2] if a.ndim == 3 else 1)
    msg = imgad.numpy_to_image(a, enc, tm.ns_to_stamp(42), 'cam', step=row + pad)
    assert (
        isinstance(msg, Image)
        and msg.step == row + pad
        and len(msg.data) == (row + pad) * a.shape[0]
    )
    # garbage in the padding must not leak into the pixels
    raw = bytearray(msg.data)
    for r in range(a.shape[0]):
        raw[r * msg.step + row:(r + 1) * msg.step] = b'\xff' * pad
    msg.data = bytes(raw)
    back = imgad.image_to_numpy(msg)
    assert back.dtype == a.dtype and np.array_equal(back, a)
    assert tm.stamp_to_ns(msg.header.stamp) == 42 and msg.header.frame_id == 'cam'


@pytest.mark.parametrize('big', [False, True])
def test_16_bit_byte_order(big):
    a = np.array([[1, 258, 65535]], np.uint16)
    msg = imgad.numpy_to_image(a, 'mono16', step=8, is_bigendian=big)
    first = bytes(msg.data[:2])
    assert first == (b'\x00\x01' if big else b'\x01\x00')
    assert msg.is_bigendian == big
    assert np.array_equal(imgad.image_to_numpy(msg), a)


def test_hand_built_message_with_last_row_unpadded():
    # some drivers omit the padding of the last row
    a = rand('bgr8')
    step = a.shape[1] * 3 + 5
    data = b''.join(a[r].tobytes() + b'\x00' * 5 for r in range(a.shape[0]))[:-5]
    msg = Image(height=a.shape[0], width=a.shape[1], encoding='bgr8', step=step, data=data)
    assert np.array_equal(imgad.image_to_numpy(msg), a)


def test_colour_orders_to_bgr():
    bgr = rand('bgr8')
    for enc, arr in (('rgb8', bgr[..., ::-1]), ('bgr8', bgr),
                     ('bgra8', np.dstack([bgr, np.full(bgr.shape[:2], 9, np.uint8)])),
                     ('rgba8', np.dstack([bgr[..., ::-1], np.full(bgr.shape[:2], 9, np.uint8)]))):
        out = imgad.image_to_bgr_or_mono(imgad.numpy_to_image(np.ascontiguousarray(arr), enc))
        assert out.flags['C_CONTIGUOUS'] and np.array_equal(out, bgr), enc
    mono = rand('mono8')
    assert np.array_equal(imgad.image_to_bgr_or_mono(imgad.numpy_to_image(mono, 'mono8')), mono)
    m16 = np.array([[0, 256, 65535]], np.uint16)
    assert np.array_equal(
        imgad.image_to_bgr_or_mono(imgad.numpy_to_image(m16, 'mono16')), [[0, 1, 255]]
    )


def test_bad_images_raise_clear_errors():
    a = rand('bgr8')
    msg = imgad.numpy_to_image(a, 'bgr8')
    msg.encoding = 'yuv422'
    with pytest.raises(imgad.ImageConversionError, match='unsupported image encoding'):
        imgad.image_to_numpy(msg)
    msg = imgad.numpy_to_image(a, 'bgr8')
    msg.data = bytes(msg.data)[:-1]
    with pytest.raises(imgad.ImageConversionError, match='bytes'):
        imgad.image_to_numpy(msg)
    msg = imgad.numpy_to_image(a, 'bgr8')
    msg.step = a.shape[1] * 3 - 1
    with pytest.raises(imgad.ImageConversionError, match='step'):
        imgad.image_to_numpy(msg)
    with pytest.raises(imgad.ImageConversionError, match='no pixels'):
        imgad.image_to_numpy(Image(encoding='mono8'))
    with pytest.raises(imgad.ImageConversionError, match='dtype'):
        imgad.numpy_to_image(a.astype(np.uint16), 'bgr8')
    with pytest.raises(imgad.ImageConversionError, match='shape'):
        imgad.numpy_to_image(a[..., 0], 'bgr8')
    with pytest.raises(imgad.ImageConversionError, match='unsupported'):
        imgad.numpy_to_image(a, 'jpeg')


def test_camera_info_round_trip_and_pinhole_model():
    d = {
        'width': 640,
        'height': 480,
        'distortion_model': 'plumb_bob',
        'D': [-0.1, 0.02, 0.001, -0.002, 0.0],
        'K': [1300.0, 0.0, 321.0, 0.0, 1310.0, 238.0, 0.0, 0.0, 1.0],
        'R': list(np.eye(3).ravel()),
        'P': [1300.0, 0.0, 321.0, 0.0, 0.0, 1310.0, 238.0, 0.0, 0.0, 0.0, 1.0, 0.0],
        'binning_x': 0,
        'binning_y': 0,
        'roi': {'x_offset': 0, 'y_offset': 0, 'width': 0, 'height': 0, 'do_rectify': False},
    }
    msg = imgad.dict_to_camera_info(d, tm.ns_to_stamp(5), 'cam')
    assert isinstance(msg, CameraInfo)
    back = imgad.camera_info_to_dict(msg)
    for k in ('width', 'height', 'distortion_model', 'binning_x', 'binning_y', 'roi'):
        assert back[k] == d[k]
    for k in ('D', 'K', 'R', 'P'):
        assert np.allclose(back[k], d[k])
    cam = PinholeCamera.from_camera_info(back)
    assert np.allclose(cam.K, np.reshape(d['K'], (3, 3))) and np.allclose(cam.D[:5], d['D'])
    # and back again through the camera's own fields
    again = imgad.camera_info_to_dict(imgad.dict_to_camera_info(cam.camera_info_fields()))
    assert np.allclose(again['K'], d['K']) and np.allclose(again['D'], d['D'])


def test_uncalibrated_camera_info_is_refused():
    with pytest.raises(imgad.ImageConversionError, match='intrinsics'):
        imgad.camera_info_to_dict(CameraInfo(width=640, height=480))

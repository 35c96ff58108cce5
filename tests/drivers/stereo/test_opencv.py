"""The OpenCV backend: a missing device is a clear error."""


import pytest

from impep.drivers import DeviceNotFound, open_stereo


def test_opencv_missing_device_is_a_clear_error():
    with pytest.raises(DeviceNotFound, match="video device 97 cannot be opened"):
        open_stereo("opencv://97,98")
    with pytest.raises(ValueError, match="opencv://0,1"):
        open_stereo("opencv://left")

"""Shared fixtures: every physics test runs on ``cpu``, and on ``cuda:0`` when this machine has one."""

import pytest
import warp as wp

wp.config.log_level = wp.LOG_ERROR
wp.init()

DEVICES = ["cpu"] + (["cuda:0"] if wp.get_cuda_device_count() > 0 else [])


@pytest.fixture(params=DEVICES)
def device(request):
    return request.param


@pytest.fixture
def has_cuda():
    return wp.get_cuda_device_count() > 0

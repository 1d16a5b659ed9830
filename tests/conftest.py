"""Test harness: Taichi is initialised once per pytest session, on the CPU, without fallback.

The precision is taken from TAICHI_LBMDEM_TEST_FP (default 64); tests that need a particular
precision run the CLI in a subprocess instead.
"""

import os

import pytest

from taichi_lbmdem import runtime

FP = int(os.environ.get("TAICHI_LBMDEM_TEST_FP", "64"))


@pytest.fixture(scope="session", autouse=True)
def taichi_runtime():
    runtime.init("cpu", FP)
    yield

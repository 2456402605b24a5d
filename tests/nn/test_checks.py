"""The one size / switch check (magicgnn._checks) and the one pair mask (magicgnn.nn.pair_mask)."""
import subprocess
import sys

import numpy as np
import pytest
import torch

from magicgnn._checks import MUST_BE, check_bool, is_positive_int, positive_int
from magicgnn.nn import pair_mask


@pytest.mark.parametrize("value", [1, 7, np.int64(3), np.int16(2)])
def test_positive_int_accepts_whole_numbers_and_returns_int(value):
    out = positive_int("n", value)
    assert out == value and type(out) is int
    assert is_positive_int(value)


@pytest.mark.parametrize("value", [0, -1, True, False, np.bool_(True), 2.0, "3", None])
def test_positive_int_refuses_the_rest_in_both_wordings(value):
    assert not is_positive_int(value)
    with pytest.raises(ValueError, match=r"^n: expected a positive int, got "):
        positive_int("n", value)
    with pytest.raises(ValueError, match=r"^n must be a positive int, got "):
        positive_int("n", value, message=MUST_BE)


def test_positive_int_optional():
    assert positive_int("n", None, optional=True) is None
    assert positive_int("n", 4, optional=True) == 4
    with pytest.raises(ValueError, match=r"^n: expected None or a positive int, got 0$"):
        positive_int("n", 0, optional=True)


def test_check_bool():
    assert check_bool("flag", True) is True and check_bool("flag", False) is False
    for value in (0, 1, None, "yes", np.bool_(True)):
        with pytest.raises(ValueError, match="flag: expected a bool"):
            check_bool("flag", value)


def test_checks_load_no_torch():
    code = "import sys, magicgnn._checks; print('torch' in sys.modules, 'numpy' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False False"


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64, torch.bool])
def test_pair_mask_without_self_loops(dtype):
    r = torch.tensor([[1, 1, 0], [1, 1, 1]]).to(dtype)
    s = torch.tensor([[1, 0, 1], [0, 1, 1]]).to(dtype)
    full = pair_mask(r, s)
    assert full.dtype == dtype
    assert torch.equal(full, (r.unsqueeze(-1).float() * s.unsqueeze(-2).float()).to(dtype))
    no_loops = pair_mask(r, s, self_loops=False)
    assert no_loops.dtype == dtype
    eye = torch.eye(3, dtype=torch.bool)
    assert not no_loops[:, eye].any()
    assert torch.equal(no_loops[:, ~eye], full[:, ~eye])

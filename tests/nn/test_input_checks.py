"""The layers refuse inputs that used to fail obscurely or pass silently (each names the argument)."""
import numpy as np
import pytest
import torch

from magicgnn import CommStack, DenseDiffGATConv, DiffGATConv, Scheduler

torch.set_num_threads(1)
EDGES = torch.tensor([[0, 1, 2], [1, 2, 0]])


def dense_call(layer, x, mask=None):
    return layer(x, torch.ones(x.size(1), x.size(1)), mask)


CALLS = {
    "DiffGATConv": (lambda: DiffGATConv(4, 3), lambda m, x, mask=None: m(x[0], EDGES)),
    "DenseDiffGATConv": (lambda: DenseDiffGATConv(4, 3), dense_call),
    "Scheduler": (lambda: Scheduler(4), lambda m, x, mask=None: m(x, mask)),
    "CommStack": (lambda: CommStack(4, 4), lambda m, x, mask=None: m(x, mask)),
}


@pytest.mark.parametrize("name", CALLS)
@pytest.mark.parametrize("dtype, match", [(torch.float64, "dtype torch.float64 but the layer"),
                                          (torch.int64, "floating-point")])
def test_a_wrong_dtype_names_x(name, dtype, match):
    make, call = CALLS[name]
    with pytest.raises(ValueError, match=match):
        call(make(), (torch.randn(2, 3, 4) * 3).to(dtype))


@pytest.mark.parametrize("name", CALLS)
@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_non_finite_features_are_refused(name, bad):
    make, call = CALLS[name]
    x = torch.randn(2, 3, 4)
    x[0, 1, 2] = bad
    with pytest.raises(ValueError, match="must be finite"):
        call(make(), x)


def test_the_private_fast_path_skips_the_finiteness_check():
    stack = CommStack(4, 4)
    x = torch.randn(2, 3, 4)
    x[0, 0, 0] = float("nan")
    stack(x, _trusted=True)  # the policies' hot path: no host sync for the check
    DenseDiffGATConv(4, 3)(x, torch.ones(3, 3), _trusted=True)


@pytest.mark.parametrize("name", ["DenseDiffGATConv", "Scheduler", "CommStack"])
def test_a_mask_must_be_bool_or_zero_one(name):
    make, call = CALLS[name]
    layer, x = make(), torch.randn(2, 3, 4)
    with pytest.raises(ValueError, match="mask must be bool or hold only 0 and 1"):
        call(layer, x, torch.full((2, 3), 0.5))
    call(layer, x, torch.tensor([[1.0, 0.0, 1.0], [1.0, 1.0, 0.0]]))  # 0/1 floats are fine


@pytest.mark.parametrize("cls", [DiffGATConv, DenseDiffGATConv])
@pytest.mark.parametrize("args, name", [((8.5, 4), "in_channels"), ((8, 4.0), "out_channels"),
                                        ((True, 4), "in_channels"), ((0, 4), "in_channels")])
def test_layer_sizes_must_be_positive_ints(cls, args, name):
    with pytest.raises(ValueError, match=f"{name} must be a positive int"):
        cls(*args)


def test_numpy_integer_sizes_are_accepted():
    assert DiffGATConv(np.int64(8), np.int32(4)).in_channels == 8
    assert CommStack(np.int64(4), 4).in_channels == 4
    with pytest.raises(ValueError, match="in_channels must be a positive int"):
        Scheduler(2.5)

"""check_shape: the shape contract at public API boundaries."""
import pytest
import torch

from tilegen_mi.errors import InputError
from tilegen_mi.shapes import check_shape


def test_names_numbers_alternatives_and_wildcards():
    assert check_shape(torch.zeros(2, 3, 8, 8), "B,3,H,W") == {"B": 2, "H": 8, "W": 8}
    assert check_shape(torch.zeros(1, 6, 4, 5), "B,5|6,H,W")["W"] == 5
    check_shape(torch.zeros(1, 2, 3), "*,2,*")
    dims = check_shape(torch.zeros(1, 3, 8, 8), "B,3,H,W")
    check_shape(torch.zeros(1, 1, 8, 8), "B,1,H,W", dims=dims)  # the same H, W across tensors
    with pytest.raises(InputError, match=r"height must have shape \(B, 1, H, W\) with B=1, H=8, W=8, got \(1, 1, 8, 9\)"):
        check_shape(torch.zeros(1, 1, 8, 9), "B,1,H,W", "height", dims=dims)


@pytest.mark.parametrize("bad,spec", [((1, 4, 8, 8), "B,3,H,W"), ((3, 8, 8), "B,3,H,W"), ((1, 1, 4, 5), "1,1,M,M"),
                                      ((1, 7, 2, 2), "B,5|6,H,W")])
def test_mismatch_is_a_one_line_user_error(bad, spec):
    with pytest.raises(InputError) as e:
        check_shape(torch.zeros(bad), spec, "x")
    assert str(tuple(bad)) in str(e.value) and "\n" not in str(e.value)
    assert isinstance(e.value, ValueError)


def test_not_a_tensor():
    with pytest.raises(InputError, match="must be a torch.Tensor"):
        check_shape([1, 2, 3], "B,3,H,W", "photo")


def test_public_boundaries_use_it():
    from tilegen_mi.capture import check_inputs
    from tilegen_mi.features import get_extractor
    from tilegen_mi.maps.material import Material

    with pytest.raises(InputError, match="photo must have shape"):
        check_inputs(torch.zeros(1, 4, 16, 16), "stone", None, "gan", 16)
    with pytest.raises(InputError, match="pattern must have shape"):
        check_inputs(torch.zeros(1, 3, 16, 16), "tile", torch.zeros(1, 1, 16, 32), "gan", 16)
    with pytest.raises(InputError, match="feature extractor input"):
        get_extractor()(torch.zeros(1, 1, 32, 32))
    with pytest.raises(ValueError, match="map channels"):
        Material.from_channels(torch.zeros(1, 4, 8, 8))

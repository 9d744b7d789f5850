import numpy as np
import pytest
import torch

from uns_pose.errors import UnsPoseError
from uns_pose.features.dinov2 import DinoV2, load_dinov2


def test_official_state_dict_round_trip(tmp_path):
    torch.manual_seed(0)
    model = DinoV2("dinov2_s").eval()
    for p in model.parameters():
        torch.nn.init.normal_(p, std=0.02)
    keys = set(model.state_dict())
    for key in ("cls_token", "pos_embed", "mask_token", "patch_embed.proj.weight", "blocks.0.attn.qkv.weight",
                "blocks.11.ls2.gamma", "blocks.3.mlp.fc1.bias", "norm.weight"):
        assert key in keys
    assert model.state_dict()["pos_embed"].shape == (1, 1 + 37 * 37, 384)
    path = tmp_path / "dinov2_vits14_pretrain.pth"
    torch.save(model.state_dict(), path)
    loaded = load_dinov2("dinov2_s", path)
    x = torch.rand(1, 3, 448, 448)
    with torch.no_grad():
        a, b = model.patch_features(x), loaded.patch_features(x)
    assert a.shape == (1, 384, 32, 32)
    assert torch.equal(a, b)


def _cubic_resize_naive(values: np.ndarray, out_size: int, scale: float) -> np.ndarray:
    """Resize axis 0 of ``values`` the way the official rule asks for, written out: output cell d
    samples the source at (d + 0.5) / scale - 0.5 with Keys' cubic kernel (A = -0.75, PyTorch's
    bicubic), indices clamped at the border."""
    A = -0.75
    near = lambda x: ((A + 2) * x - (A + 3)) * x * x + 1  # noqa: E731  |x| <= 1
    far = lambda x: ((A * x - 5 * A) * x + 8 * A) * x - 4 * A  # noqa: E731  1 < |x| < 2
    out = np.zeros((out_size,) + values.shape[1:])
    for d in range(out_size):
        src = (d + 0.5) / scale - 0.5
        i0 = int(np.floor(src))
        t = src - i0
        for k, w in zip(range(-1, 3), (far(t + 1), near(t), near(1 - t), far(2 - t))):
            out[d] += w * values[min(max(i0 + k, 0), len(values) - 1)]
    return out


@pytest.mark.parametrize("rows, cols", [(32, 32), (24, 32)])
def test_position_embedding_resize_matches_the_official_rule(rows, cols):
    """Official DINOv2: bicubic with scale_factor (n + 0.1) / 37 per axis (rows first), no antialias,
    checked against the rule written out by hand rather than against a second torch call."""
    model = DinoV2("dinov2_s")
    torch.nn.init.normal_(model.pos_embed)
    pe = model.interpolate_pos_encoding(rows, cols)
    assert pe.shape == (1, 1 + rows * cols, 384)
    assert torch.equal(pe[:, 0], model.pos_embed[:, 0])  # the class token's embedding is kept
    grid = model.pos_embed[0, 1:].detach().double().numpy().reshape(37, 37, -1)
    expected = _cubic_resize_naive(grid, rows, (rows + 0.1) / 37)
    expected = _cubic_resize_naive(expected.transpose(1, 0, 2), cols, (cols + 0.1) / 37).transpose(1, 0, 2)
    np.testing.assert_allclose(pe[0, 1:].detach().numpy().reshape(rows, cols, -1), expected, atol=5e-5)  # float32 rounding
    assert model.interpolate_pos_encoding(37, 37) is model.pos_embed


def test_mismatched_checkpoint_is_a_clear_error(tmp_path):
    path = tmp_path / "wrong.pth"
    torch.save({"foo": torch.zeros(1)}, path)
    with pytest.raises(UnsPoseError, match="not an official dinov2_s checkpoint"):
        load_dinov2("dinov2_s", path)
    with pytest.raises(UnsPoseError, match="multiples of 14"):
        DinoV2("dinov2_s").forward_tokens(torch.zeros(1, 3, 30, 30))

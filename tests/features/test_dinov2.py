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


def test_position_embedding_resize_matches_the_official_rule():
    model = DinoV2("dinov2_s")
    torch.nn.init.normal_(model.pos_embed)
    pe = model.interpolate_pos_encoding(32, 32)
    assert pe.shape == (1, 1 + 32 * 32, 384)
    grid = model.pos_embed[:, 1:].reshape(1, 37, 37, -1).permute(0, 3, 1, 2)
    ref = torch.nn.functional.interpolate(grid, scale_factor=(32.1 / 37, 32.1 / 37), mode="bicubic", antialias=False)
    assert torch.allclose(pe[:, 1:], ref.permute(0, 2, 3, 1).reshape(1, 1024, -1))
    assert model.interpolate_pos_encoding(37, 37) is model.pos_embed


def test_mismatched_checkpoint_is_a_clear_error(tmp_path):
    path = tmp_path / "wrong.pth"
    torch.save({"foo": torch.zeros(1)}, path)
    with pytest.raises(UnsPoseError, match="not an official dinov2_s checkpoint"):
        load_dinov2("dinov2_s", path)
    with pytest.raises(UnsPoseError, match="multiples of 14"):
        DinoV2("dinov2_s").forward_tokens(torch.zeros(1, 3, 30, 30))

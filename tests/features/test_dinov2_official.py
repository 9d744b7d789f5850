"""Our DINOv2 against FAIR's own modules (PyPI ``dinov2==0.0.1.dev2``, installed with ``--no-deps``:
its ``vision_transformer.py`` needs torch alone and prints "xFormers not available"). The same
random weights are loaded into both, strictly, and every token compared in fp32."""

import os

import pytest
import torch

from uns_pose.features.dinov2 import IMAGENET_MEAN, IMAGENET_STD, DinoV2

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")  # xFormers' absence is announced as warnings


@pytest.fixture(scope="module")
def official():
    try:
        from dinov2.models import vision_transformer
    except ImportError:
        if os.environ.get("CI") == "true":  # .ci/run installs it; a skip there would hide a broken install
            pytest.fail("FAIR's dinov2 is not installed; .ci/run installs it with pip install --no-deps dinov2==0.0.1.dev2")
        pytest.skip("FAIR's dinov2 is not installed (pip install --no-deps dinov2==0.0.1.dev2)")
    return vision_transformer


@pytest.mark.parametrize("arch, builder", [("dinov2_s", "vit_small"), ("dinov2_b", "vit_base")])
def test_patch_and_class_tokens_equal_the_official_implementation(official, arch, builder):
    torch.manual_seed(0)
    theirs = getattr(official, builder)(patch_size=14, img_size=518, init_values=1.0, block_chunks=0).eval()
    for p in theirs.parameters():  # away from the zero/one initialisation, so every weight matters
        torch.nn.init.normal_(p, std=0.02)
    ours = DinoV2(arch).eval()
    ours.load_state_dict(theirs.state_dict(), strict=True)  # the official key names and shapes, none missing or extra
    mean, std = torch.tensor(IMAGENET_MEAN)[:, None, None], torch.tensor(IMAGENET_STD)[:, None, None]
    for h, w in ((224, 224), (448, 448), (448, 336), (336, 448)):  # position-embedding resize included, both non-square ways
        images = torch.rand(1, 3, h, w)
        with torch.no_grad():
            expected = theirs.forward_features((images - mean) / std)
            patches = ours.patch_features(images)  # normalises with the ImageNet mean and std itself
            cls = ours.forward_tokens((images - mean) / std)[:, 0]
        assert patches.shape == (1, ours.embed_dim, h // 14, w // 14)
        official_patches = expected["x_norm_patchtokens"].transpose(1, 2).reshape(patches.shape)
        assert (patches - official_patches).abs().max() <= 1e-5, (h, w)
        assert (cls - expected["x_norm_clstoken"]).abs().max() <= 1e-5, (h, w)


@pytest.mark.parametrize("arch, builder", [("dinov2_s_reg", "vit_small"), ("dinov2_b_reg", "vit_base")])
def test_the_register_models_keys_and_tokens(official, arch, builder):
    """The PyPI release predates registers, so it cannot be the whole oracle: its layers (patch
    embedding, blocks, norm) run here with the registered models' two documented differences
    written into the test — 4 register tokens without position embedding right after the class
    token, and the position embedding resized to the exact grid with antialiasing (the official
    hub's ``interpolate_offset=0.0, interpolate_antialias=True``)."""
    import torch.nn.functional as F

    torch.manual_seed(1)
    theirs = getattr(official, builder)(patch_size=14, img_size=518, init_values=1.0, block_chunks=0).eval()
    for p in theirs.parameters():
        torch.nn.init.normal_(p, std=0.02)
    registers = torch.randn(1, 4, theirs.embed_dim) * 0.5
    ours = DinoV2(arch).eval()
    ours.load_state_dict({**theirs.state_dict(), "register_tokens": registers}, strict=True)  # the official key name and shape
    assert ours.state_dict()["register_tokens"].shape == (1, 4, ours.embed_dim)
    mean, std = torch.tensor(IMAGENET_MEAN)[:, None, None], torch.tensor(IMAGENET_STD)[:, None, None]
    h, w = 448, 336
    images = torch.rand(1, 3, h, w)
    x = (images - mean) / std
    with torch.no_grad():
        grid = theirs.pos_embed[:, 1:].reshape(1, 37, 37, -1).permute(0, 3, 1, 2)
        grid = F.interpolate(grid, size=(h // 14, w // 14), mode="bicubic", antialias=True)
        grid = grid.permute(0, 2, 3, 1).reshape(1, -1, theirs.embed_dim)
        tokens = torch.cat([theirs.cls_token, theirs.patch_embed(x)], 1) + torch.cat([theirs.pos_embed[:, :1], grid], 1)
        tokens = torch.cat([tokens[:, :1], registers, tokens[:, 1:]], 1)
        for block in theirs.blocks:
            tokens = block(tokens)
        expected = theirs.norm(tokens)
        got = ours.forward_tokens(x)
        patches = ours.patch_features(images)
    assert got.shape == (1, 1 + 4 + (h // 14) * (w // 14), ours.embed_dim)
    assert (got - expected).abs().max() <= 1e-5
    assert (patches - expected[:, 5:].transpose(1, 2).reshape(patches.shape)).abs().max() <= 1e-5  # registers are not patches

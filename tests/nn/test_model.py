"""Tests of sspe.nn.model: outputs per variant, sampling source, end-to-end gradients and training."""

import pytest
import torch

from sspe.config import VARIANTS, make_config
from sspe.data.targets import vector_field_targets
from sspe.geometry import project_points
from sspe.losses import total_loss
from sspe.nn import build_model
from sspe.nn.backbone import ResNet18OS8

POSE_KEYS = {"quaternion", "R", "translation", "features", "valid", "pixels", "sample_mask"}


def tiny_batch(B=2, H=64, W=64, n=9):
    """A square object in front of the camera with consistent mask, keypoints, pose and targets."""
    torch.manual_seed(0)
    K = torch.tensor([[60.0, 0, W / 2 - 0.5], [0, 60.0, H / 2 - 0.5], [0, 0, 1]]).expand(B, 3, 3).clone()
    R = torch.eye(3).expand(B, 3, 3).clone()
    t = torch.tensor([[5.0, -5.0, 600.0], [-10.0, 0.0, 650.0]])[:B]
    kpts_3d = torch.randn(n, 3) * 40
    kpts_2d = project_points(kpts_3d, K, R, t)  # (B, n, 2)
    mask = torch.zeros(B, H, W, dtype=torch.bool)
    mask[:, 20:44, 18:46] = True
    images = torch.rand(B, 3, H, W) * 0.2 + mask[:, None] * 0.6
    return {"images": images, "K": K, "mask": mask, "R": R, "t": t, "kpts_3d": kpts_3d,
            "vectors": vector_field_targets(mask, kpts_2d)}


@pytest.mark.parametrize("name", list(VARIANTS))
def test_outputs_per_variant(name):
    cfg = make_config(name, "tiny")
    model = build_model(cfg)
    b = tiny_batch(H=32, W=40)
    out = model(b["images"], b["K"], b["mask"], generator=torch.Generator().manual_seed(0))
    assert out["seg"].shape == (2, 2, 32, 40) and out["vectors"].shape == (2, 9, 2, 32, 40)
    if not cfg.model.pose_head:
        assert model.head is None and not POSE_KEYS & set(out)
        return
    assert POSE_KEYS <= set(out)
    h = cfg.model.m_vectors // 2 if cfg.model.pairwise else cfg.model.m_vectors
    assert out["features"].shape == (2, 9, h, cfg.model.local_widths[-1])
    assert out["pixels"].shape == (2, 9, cfg.model.m_vectors)
    assert out["quaternion"].shape == (2, 4) and out["R"].shape == (2, 3, 3) and out["translation"].shape == (2, 3)
    assert out["valid"].dtype == torch.bool and out["valid"].all()
    assert bool(b["mask"].reshape(2, -1).gather(1, out["pixels"].reshape(2, -1)).all())  # gt-mask draws


def test_sampling_source_follows_mode():
    model = build_model(make_config("SSPE-ours", "tiny"))
    b = tiny_batch(H=32, W=32)
    with pytest.raises(ValueError, match=r"expected mask of shape \(2, 32, 32\) \(training samples"):
        model(b["images"], b["K"])
    with pytest.raises(ValueError, match=r"expected K of shape \(2, 3, 3\)"):
        model(b["images"], None, b["mask"])
    model.eval()
    with torch.no_grad():
        out = model(b["images"], b["K"])  # test time: predicted mask, no gt needed
    assert torch.equal(out["sample_mask"], out["seg"].argmax(1) == 1)
    flat = out["sample_mask"].reshape(2, -1)
    for i in range(2):
        if out["valid"][i]:
            assert bool(flat[i][out["pixels"][i]].all())
        else:
            assert not flat[i].any()
    oracle = build_model(make_config("SSPE-ours", "tiny", **{"model.sample_test": "gt"})).eval()
    with torch.no_grad():
        assert torch.equal(oracle(b["images"], b["K"], b["mask"])["sample_mask"], b["mask"])


def test_a_training_mask_of_a_few_pixels_leaves_the_sample_out_of_the_pose_terms():
    from sspe.nn.model import MIN_TRAIN_PIXELS

    model = build_model(make_config("SSPE-ours", "tiny", **{"model.sample_test": "gt"}))
    b = tiny_batch(H=32, W=32)
    mask = b["mask"].clone()
    mask[1] = False
    mask[1].view(-1)[:MIN_TRAIN_PIXELS - 1] = True  # one pixel too few: its size says nothing
    out = model(b["images"], b["K"], mask, generator=torch.Generator().manual_seed(0))
    assert out["valid"].tolist() == [True, False]
    mask[1].view(-1)[MIN_TRAIN_PIXELS - 1] = True  # exactly the minimum
    assert model(b["images"], b["K"], mask)["valid"].tolist() == [True, True]
    mask[1] = False
    mask[1, 0, 0] = True
    model.eval()  # at test time a prediction is still made (and scored) from any non-empty mask
    with torch.no_grad():
        assert model(b["images"], b["K"], mask)["valid"].tolist() == [True, True]
    # and the left-out sample adds nothing to the pose loss
    model.train()
    out = model(b["images"], b["K"], mask, generator=torch.Generator().manual_seed(0))
    cfg = make_config("SSPE-ours", "tiny").loss
    batch = {"mask": mask, "vectors": b["vectors"], "R": b["R"], "t": b["t"], "kpts_3d": b["kpts_3d"]}
    _, terms = total_loss(out, batch, cfg, generator=torch.Generator().manual_seed(0))
    from sspe.losses import pose_loss
    alone = pose_loss(out["R"][:1], out["translation"][:1], b["R"][:1], b["t"][:1], b["kpts_3d"])
    assert torch.allclose(terms["pose"], alone)


def test_pose_loss_alone_reaches_first_convolution():
    cfg = make_config("SSPE-ours", "tiny", loss={"lambda_s": 0.0, "lambda_k": 0.0, "lambda_t": 0.0, "lambda_p": 1.0})
    model = build_model(cfg)
    b = tiny_batch()
    out = model(b["images"], b["K"], b["mask"], generator=torch.Generator().manual_seed(0))
    total, terms = total_loss(out, b, cfg.loss)
    assert set(terms) == {"pose", "total"}
    total.backward()
    grad = model.pvnet.backbone.conv1.weight.grad
    assert grad is not None and grad.abs().sum() > 0


def test_triplet_alone_reaches_first_convolution():
    cfg = make_config("SSPE-ours", "tiny", loss={"lambda_s": 0.0, "lambda_k": 0.0, "lambda_p": 0.0})
    model = build_model(cfg)
    b = tiny_batch()
    out = model(b["images"], b["K"], b["mask"], generator=torch.Generator().manual_seed(0))
    total_loss(out, b, cfg.loss)[0].backward()
    assert model.pvnet.backbone.conv1.weight.grad.abs().sum() > 0


def test_few_steps_reduce_total_loss():
    cfg = make_config("SSPE-ours", "tiny")
    torch.manual_seed(0)
    model = build_model(cfg)
    b = tiny_batch()
    opt = torch.optim.Adam(model.parameters(), lr=cfg.train.lr)
    losses = []
    for _ in range(8):
        out = model(b["images"], b["K"], b["mask"], generator=torch.Generator().manual_seed(0))
        total, _ = total_loss(out, b, cfg.loss)
        opt.zero_grad()
        total.backward()
        opt.step()
        losses.append(total.item())
    assert losses[-1] < 0.9 * losses[0], losses


def test_pretrained_weights_from_config(tmp_path):
    src = ResNet18OS8(3, 16)
    with torch.no_grad():
        src.conv1.weight.normal_()
    path = tmp_path / "r18.pth"
    torch.save({**src.state_dict(), "fc.weight": torch.zeros(1000, 128), "fc.bias": torch.zeros(1000)}, path)
    model = build_model(make_config("SSPE-r", "tiny", **{"model.pretrained": str(path)}))
    assert torch.equal(model.pvnet.backbone.conv1.weight, src.conv1.weight)
    with pytest.raises(FileNotFoundError):
        build_model(make_config("SSPE-r", "tiny", **{"model.pretrained": str(tmp_path / "none.pth")}))


def test_build_model_bad_config():
    with pytest.raises(ValueError, match="expected a ModelConfig"):
        build_model({"n_keypoints": 9})

"""SAM 2 adapter on a tiny random ``Sam2Model`` (local save/load round trip, CPU, offline)."""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np
import pytest

from graspview.perception.base import EmptyMaskError, InvalidImageError, ModelOutputError, Prompts

pytestmark = pytest.mark.models
torch = pytest.importorskip("torch")
transformers = pytest.importorskip("transformers")

from graspview.perception.models.sam2 import Sam2Segmenter, create  # noqa: E402

SIDE = 128  # tiny model input (1024 for the released checkpoints)


def tiny_sam2_config():
    return transformers.Sam2Config(
        vision_config=dict(
            model_type="sam2_vision_model",
            backbone_config=dict(
                model_type="sam2_hiera_det_model",
                image_size=[SIDE, SIDE],
                hidden_size=8,
                blocks_per_stage=[1, 1, 2, 1],
                embed_dim_per_stage=[8, 16, 32, 64],
                num_attention_heads_per_stage=[1, 1, 1, 1],
                window_size_per_stage=[4, 4, 4, 4],
                global_attention_blocks=[3],
                window_positional_embedding_background_size=[2, 2],
            ),
            backbone_channel_list=[64, 32, 16, 8],
            backbone_feature_sizes=[[SIDE // 4] * 2, [SIDE // 8] * 2, [SIDE // 16] * 2],
            fpn_hidden_size=32,
        ),
        prompt_encoder_config=dict(
            hidden_size=32, image_size=SIDE, patch_size=16, mask_input_channels=4
        ),
        mask_decoder_config=dict(
            hidden_size=32, mlp_dim=64, num_attention_heads=2, iou_head_hidden_dim=32
        ),
    )


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("sam2-tiny")
    transformers.Sam2Model(tiny_sam2_config()).save_pretrained(path)
    return path


@pytest.fixture
def segmenter(checkpoint, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    return Sam2Segmenter(checkpoint, device="cpu")


IMAGE = np.random.default_rng(0).integers(0, 255, size=(120, 160, 3), dtype=np.uint8)


def test_round_trip_and_real_forward_box_and_points(segmenter, checkpoint):
    reference = transformers.Sam2Model.from_pretrained(checkpoint)
    for a, b in zip(reference.state_dict().values(), segmenter.model.state_dict().values()):
        assert torch.equal(a, b)
    prompts = Prompts(boxes=np.array([[20.0, 30.0, 90.0, 100.0]]), scores=np.array([0.9]))
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        try:
            mask = segmenter.segment(IMAGE, prompts)
        except EmptyMaskError:
            mask = None  # a random model may cut nothing; the output contract is tested below
        times.append(time.perf_counter() - t0)
    print(
        f"SAM2 tiny ({SIDE}px input), one box on 120x160: {np.round(np.array(times) * 1e3, 1)} ms"
    )
    if mask is not None:
        assert mask.mask.shape == (120, 160) and mask.mask.dtype == bool and 0 <= mask.score <= 1
    # Points alone, and a box with points, run through the real model without shape errors.
    points = np.array([[50.0, 60.0], [10.0, 10.0]])
    for boxes in (np.zeros((0, 4)), np.array([[20.0, 30.0, 90.0, 100.0]])):
        both = Prompts(boxes=boxes, points=points, point_labels=np.array([1, 0]))
        try:
            assert segmenter.segment(IMAGE, both).mask.shape == (120, 160)
        except EmptyMaskError:
            pass


def _fake_output(logits: torch.Tensor, iou: list[float]):
    def forward(**kwargs):
        forward.kwargs = kwargs
        return SimpleNamespace(pred_masks=logits[None, None], iou_scores=torch.tensor([[iou]]))

    return forward


def test_prompt_scaling_and_mask_resize_back_to_image(segmenter, monkeypatch):
    low = torch.full((1, 32, 32), -5.0)
    low[0, :, :16] = 5.0  # left half of the model's square
    fake = _fake_output(low, [0.7])
    monkeypatch.setattr(segmenter.model, "forward", fake)
    prompts = Prompts(
        boxes=np.array([[0.0, 0.0, 10.0, 10.0], [16.0, 12.0, 80.0, 60.0]]),
        scores=np.array([0.2, 0.8]),  # the better box is the second
        points=np.array([[40.0, 30.0]]),
        point_labels=np.array([1]),
    )
    mask = segmenter.segment(IMAGE, prompts)
    assert mask.mask.shape == (120, 160) and mask.score == pytest.approx(0.7)
    assert mask.mask[:, :79].all() and not mask.mask[:, 81:].any()  # left half of the *image*
    sx, sy = SIDE / 160, SIDE / 120
    np.testing.assert_allclose(
        fake.kwargs["input_boxes"][0, 0].numpy(), [16 * sx, 12 * sy, 80 * sx, 60 * sy], rtol=1e-6
    )
    np.testing.assert_allclose(
        fake.kwargs["input_points"][0, 0, 0].numpy(), [40 * sx, 30 * sy], rtol=1e-6
    )
    assert fake.kwargs["multimask_output"] is False
    assert tuple(fake.kwargs["pixel_values"].shape) == (1, 3, SIDE, SIDE)


def test_single_point_asks_for_three_masks_and_keeps_best(segmenter, monkeypatch):
    low = torch.full((3, 32, 32), -5.0)
    low[2, :16] = 5.0  # third mask: top half, best IoU
    fake = _fake_output(low, [0.1, 0.2, 0.9])
    monkeypatch.setattr(segmenter.model, "forward", fake)
    mask = segmenter.segment(
        IMAGE, Prompts(points=np.array([[5.0, 5.0]]), point_labels=np.array([1]))
    )
    assert fake.kwargs["multimask_output"] is True
    assert mask.score == pytest.approx(0.9) and mask.mask[:59].all() and not mask.mask[61:].any()


@pytest.mark.parametrize(
    "value, error",
    [(-5.0, EmptyMaskError), (5.0, EmptyMaskError), (float("nan"), ModelOutputError)],
)
def test_empty_full_and_non_finite_masks_raise(segmenter, monkeypatch, value, error):
    monkeypatch.setattr(
        segmenter.model, "forward", _fake_output(torch.full((1, 32, 32), value), [0.5])
    )
    with pytest.raises(error):
        segmenter.segment(IMAGE, Prompts(boxes=np.array([[1.0, 1.0, 50.0, 50.0]])))


def test_bad_inputs(segmenter, tmp_path):
    box = Prompts(boxes=np.array([[1.0, 1.0, 50.0, 50.0]]))
    with pytest.raises(InvalidImageError):
        segmenter.segment(IMAGE.astype(np.float32), box)
    with pytest.raises(InvalidImageError):
        segmenter.segment(IMAGE[:, :, 0], box)
    with pytest.raises(ValueError, match="at least one box or point"):
        segmenter.segment(IMAGE, Prompts())
    with pytest.raises(ValueError, match="x1 > x0"):
        segmenter.segment(IMAGE, Prompts(boxes=np.array([[50.0, 1.0, 10.0, 50.0]])))
    with pytest.raises(ValueError, match="point labels"):
        segmenter.segment(
            IMAGE, Prompts(points=np.array([[5.0, 5.0]]), point_labels=np.array([1, 1]))
        )
    with pytest.raises(ValueError, match="needs model_path"):
        create()
    from graspview.perception.models._torch import ModelLoadError

    with pytest.raises(ModelLoadError, match="does not exist"):
        Sam2Segmenter(tmp_path / "missing", device="cpu")


def test_missing_transformers_names_the_models_extra(monkeypatch, checkpoint):
    import sys

    from graspview.errors import MissingExtraError

    monkeypatch.setitem(sys.modules, "transformers", None)  # makes `import transformers` fail
    with pytest.raises(MissingExtraError) as info:
        Sam2Segmenter(checkpoint, device="cpu")
    assert info.value.extra == "models" and "graspview[models]" in str(info.value)

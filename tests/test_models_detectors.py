"""OWLv2 and Grounding DINO grounders on tiny random models with hand-made vocab files.

Each model is saved with ``save_pretrained`` into tmp_path and loaded back (with its tokenizer)
through the adapter, offline, on CPU. Box conversion and thresholds are checked with controlled
outputs patched into the loaded model.
"""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np
import pytest

from graspview.perception.base import InvalidImageError, ModelOutputError, TargetNotFound

pytestmark = pytest.mark.models
torch = pytest.importorskip("torch")
transformers = pytest.importorskip("transformers")

from graspview.perception.models.grounding_dino import GroundingDinoGrounder, detr_resize_hw  # noqa: E402
from graspview.perception.models.owlv2 import Owlv2Grounder  # noqa: E402

WORDS = ["a", "photo", "of", "red", "bottle", "blue", "mug", "the", "green", "box", "banana"]
IMAGE = np.random.default_rng(0).integers(0, 255, size=(90, 120, 3), dtype=np.uint8)


def clip_vocab_and_merges(words):
    """A CLIP BPE vocabulary in which each word is one token (built from merges of its letters)."""
    vocab = {"<|startoftext|>": 0, "<|endoftext|>": 1}
    for c in sorted(set("".join(words))):
        vocab.setdefault(c, len(vocab))
        vocab.setdefault(c + "</w>", len(vocab))
    merges = []
    for w in words:
        current = w[0]
        for i, c in enumerate(w[1:]):
            piece = c + ("</w>" if i == len(w) - 2 else "")
            if (current, piece) not in merges:
                merges.append((current, piece))
            current += piece
            vocab.setdefault(current, len(vocab))
    return vocab, merges


@pytest.fixture(scope="module")
def owl_checkpoint(tmp_path_factory):
    path = tmp_path_factory.mktemp("owlv2-tiny")
    vocab, merges = clip_vocab_and_merges(WORDS)
    tokenizer = transformers.CLIPTokenizer(vocab=vocab, merges=merges)
    assert tokenizer.convert_ids_to_tokens(tokenizer("a red bottle")["input_ids"])[1:4] == [
        "a</w>",
        "red</w>",
        "bottle</w>",
    ]
    tokenizer.save_pretrained(path)
    config = transformers.Owlv2Config(
        text_config=dict(
            vocab_size=len(vocab),
            hidden_size=32,
            intermediate_size=64,
            num_hidden_layers=1,
            num_attention_heads=2,
            max_position_embeddings=16,
            bos_token_id=0,
            eos_token_id=1,
            pad_token_id=1,
        ),
        vision_config=dict(
            hidden_size=32,
            intermediate_size=64,
            num_hidden_layers=1,
            num_attention_heads=2,
            image_size=64,
            patch_size=16,
        ),
        projection_dim=32,
    )
    torch.manual_seed(0)
    transformers.Owlv2ForObjectDetection(config).save_pretrained(path)
    return path


@pytest.fixture(scope="module")
def gdino_checkpoint(tmp_path_factory):
    path = tmp_path_factory.mktemp("gdino-tiny")
    tokens = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", *WORDS, "."]
    (path / "vocab.txt").write_text("\n".join(tokens) + "\n")
    transformers.BertTokenizer(str(path / "vocab.txt")).save_pretrained(path)
    config = transformers.GroundingDinoConfig(
        backbone_config=dict(
            model_type="swin",
            embed_dim=8,
            depths=[1, 1],
            num_heads=[1, 1],
            window_size=4,
            image_size=64,
            out_features=["stage1", "stage2"],
        ),
        text_config=dict(
            model_type="bert",
            vocab_size=len(tokens),
            hidden_size=32,
            num_hidden_layers=1,
            num_attention_heads=2,
            intermediate_size=64,
            max_position_embeddings=32,
        ),
        d_model=32,
        encoder_layers=1,
        decoder_layers=2,
        encoder_ffn_dim=64,
        decoder_ffn_dim=64,
        encoder_attention_heads=2,
        decoder_attention_heads=2,
        num_queries=10,
        num_feature_levels=2,
        encoder_n_points=2,
        decoder_n_points=2,
        max_text_len=32,
        text_enhancer_dim_feedforward=64,
        use_pretrained_backbone=False,
    )
    torch.manual_seed(0)
    transformers.GroundingDinoForObjectDetection(config).save_pretrained(path)
    return path


def _timed(fn, n=3):
    times, result = [], None
    for _ in range(n):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return result, np.round(np.array(times) * 1e3, 1)


# ----------------------------------------------------------------------------- OWLv2


def test_owlv2_round_trip_and_real_forward(owl_checkpoint, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    grounder = Owlv2Grounder(owl_checkpoint, device="cpu", score_threshold=0.0)
    reference = transformers.Owlv2ForObjectDetection.from_pretrained(owl_checkpoint)
    assert all(
        torch.equal(a, b)
        for a, b in zip(reference.state_dict().values(), grounder.model.state_dict().values())
    )
    prompts, times = _timed(lambda: grounder.ground(IMAGE, "a red bottle"))
    print(f"OWLv2 tiny (64px input) on 90x120: {times} ms")
    assert prompts.label == "a red bottle" and prompts.source == "owlv2"
    assert 1 <= len(prompts.boxes) <= 5 and np.all(np.diff(prompts.scores) <= 0)
    b = prompts.boxes
    assert np.all((b[:, 0] >= 0) & (b[:, 2] <= 120) & (b[:, 1] >= 0) & (b[:, 3] <= 90))
    strict = Owlv2Grounder(owl_checkpoint, device="cpu", score_threshold=1.0)
    with pytest.raises(TargetNotFound) as info:
        strict.ground(IMAGE, "a blue mug")
    assert info.value.query == "a blue mug"


def test_owlv2_box_conversion_uses_padded_square(owl_checkpoint, monkeypatch):
    grounder = Owlv2Grounder(owl_checkpoint, device="cpu", score_threshold=0.5)
    n = 16
    logits = torch.full((1, n, 1), -6.0)
    logits[0, 3, 0] = 4.0
    boxes = torch.full((1, n, 4), 0.1)
    boxes[0, 3] = torch.tensor([0.25, 0.25, 0.2, 0.1])  # cx, cy, w, h of the 120x120 padded square

    def forward(**kwargs):
        forward.pixels = kwargs["pixel_values"]
        return SimpleNamespace(logits=logits, pred_boxes=boxes)

    monkeypatch.setattr(grounder.model, "forward", forward)
    prompts = grounder.ground(IMAGE, "green box")
    np.testing.assert_allclose(prompts.boxes, [[18.0, 24.0, 42.0, 36.0]], atol=1e-4)
    assert prompts.scores[0] == pytest.approx(1 / (1 + np.exp(-4.0)))
    assert tuple(forward.pixels.shape) == (1, 3, 64, 64)
    boxes[0, 3, 0] = float("nan")
    with pytest.raises(ModelOutputError):
        grounder.ground(IMAGE, "green box")


def test_owlv2_bad_inputs(owl_checkpoint):
    grounder = Owlv2Grounder(owl_checkpoint, device="cpu")
    with pytest.raises(InvalidImageError):
        grounder.ground(IMAGE.astype(np.int16), "red bottle")
    with pytest.raises(ValueError, match="non-empty"):
        grounder.ground(IMAGE, "  ")


# ----------------------------------------------------------------------------- Grounding DINO


def test_detr_resize_rule():
    assert detr_resize_hw((480, 640), 800, 1333) == (800, 1067)
    assert detr_resize_hw((100, 1000), 800, 1333) == (133, 1333)
    assert detr_resize_hw((640, 480), 64, 1333) == (85, 64)


def test_grounding_dino_round_trip_and_real_forward(gdino_checkpoint, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    grounder = GroundingDinoGrounder(
        gdino_checkpoint, device="cpu", box_threshold=0.0, shortest_edge=64, longest_edge=128
    )
    reference = transformers.GroundingDinoForObjectDetection.from_pretrained(gdino_checkpoint)
    assert all(
        torch.equal(a, b)
        for a, b in zip(reference.state_dict().values(), grounder.model.state_dict().values())
    )
    prompts, times = _timed(lambda: grounder.ground(IMAGE, "The red bottle"))
    print(f"Grounding DINO tiny (64px short side) on 90x120: {times} ms")
    assert prompts.source == "grounding-dino" and 1 <= len(prompts.boxes) <= 5
    assert np.all(np.diff(prompts.scores) <= 0)
    strict = GroundingDinoGrounder(
        gdino_checkpoint, device="cpu", box_threshold=1.0, shortest_edge=64, longest_edge=128
    )
    with pytest.raises(TargetNotFound, match="red bottle"):
        strict.ground(IMAGE, "red bottle")


def test_grounding_dino_scores_only_query_tokens_and_boxes_scale_to_image(
    gdino_checkpoint, monkeypatch
):
    grounder = GroundingDinoGrounder(
        gdino_checkpoint, device="cpu", box_threshold=0.5, shortest_edge=64, longest_edge=128
    )
    ids = grounder.tokenizer(["red bottle."])["input_ids"][0]  # [CLS] red bottle . [SEP]
    assert len(ids) == 5
    logits = torch.full((1, 10, 32), -6.0)
    logits[0, 0, 0] = 9.0  # query 0 only lights up [CLS]: must not count
    logits[0, 1, 3] = 9.0  # query 1 only lights up ".": must not count
    logits[0, 2, 2] = 3.0  # query 2 matches "bottle"
    boxes = torch.full((1, 10, 4), 0.2)
    boxes[0, 2] = torch.tensor([0.5, 0.5, 0.5, 0.2])

    def forward(**kwargs):
        return SimpleNamespace(logits=logits, pred_boxes=boxes)

    monkeypatch.setattr(grounder.model, "forward", forward)
    prompts = grounder.ground(IMAGE, "red bottle")
    assert len(prompts.boxes) == 1
    np.testing.assert_allclose(prompts.boxes[0], [30.0, 36.0, 90.0, 54.0], atol=1e-4)
    assert prompts.scores[0] == pytest.approx(1 / (1 + np.exp(-3.0)))


def test_grounding_dino_unknown_words_are_not_found(gdino_checkpoint):
    grounder = GroundingDinoGrounder(
        gdino_checkpoint, device="cpu", shortest_edge=64, longest_edge=128
    )
    # Words missing from the vocabulary become [UNK], which is special: nothing left to score.
    with pytest.raises(TargetNotFound, match="zebra"):
        grounder.ground(IMAGE, "zebra")

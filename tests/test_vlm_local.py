"""Local transformers VLM adapter on a tiny random Qwen2.5-VL with a hand-made byte-level vocab.

Checks the adapter's own preprocessing against transformers' PIL image processor, the prompt
assembly (one image-pad token per merged patch, Qwen's chat format), a save/load round trip and
a real greedy generation offline on CPU.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from graspview.perception.vlm.base import VLMReplyError
from graspview.perception.vlm.prompts import SYSTEM_PROMPT, VIEW_SCORE_SCHEMA

pytestmark = pytest.mark.models
torch = pytest.importorskip("torch")
transformers = pytest.importorskip("transformers")

from graspview.perception.vlm.transformers_vlm import TransformersVLM, image_patches, smart_resize  # noqa: E402

SPECIALS = ["<|im_start|>", "<|im_end|>", "<|vision_start|>", "<|vision_end|>", "<|image_pad|>"]
IMAGE = np.random.default_rng(0).integers(0, 255, size=(60, 90, 3), dtype=np.uint8)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    from tokenizers import pre_tokenizers

    path = tmp_path_factory.mktemp("qwen25vl-tiny")
    # Byte-level BPE with no merges: every byte is a token, so any text tokenizes.
    vocab = {c: i for i, c in enumerate(sorted(pre_tokenizers.ByteLevel.alphabet()))}
    vocab["<|endoftext|>"] = len(vocab)
    tokenizer = transformers.Qwen2Tokenizer(
        vocab=vocab,
        merges=[],
        unk_token=None,
        bos_token=None,
        eos_token="<|im_end|>",
        pad_token="<|endoftext|>",
    )
    tokenizer.add_special_tokens({"additional_special_tokens": SPECIALS})
    tokenizer.save_pretrained(path)
    ids = {s: tokenizer.convert_tokens_to_ids(s) for s in SPECIALS}
    config = transformers.Qwen2_5_VLConfig(
        text_config=dict(
            vocab_size=len(tokenizer),
            hidden_size=32,
            intermediate_size=64,
            num_hidden_layers=1,
            num_attention_heads=2,
            num_key_value_heads=1,
            max_position_embeddings=1024,
            rope_parameters=dict(rope_type="default", rope_theta=10000.0, mrope_section=[2, 3, 3]),
            eos_token_id=ids["<|im_end|>"],
            pad_token_id=vocab["<|endoftext|>"],
            bos_token_id=None,
        ),
        vision_config=dict(
            depth=1,
            hidden_size=32,
            intermediate_size=64,
            num_heads=2,
            out_hidden_size=32,
            fullatt_block_indexes=[0],
        ),
        image_token_id=ids["<|image_pad|>"],
        video_token_id=vocab["<|endoftext|>"],
        vision_start_token_id=ids["<|vision_start|>"],
        vision_end_token_id=ids["<|vision_end|>"],
    )
    torch.manual_seed(0)
    transformers.Qwen2_5_VLForConditionalGeneration(config).save_pretrained(path)
    return path


@pytest.fixture
def vlm(checkpoint, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    return TransformersVLM(checkpoint, device="cpu", max_new_tokens=8, max_pixels=28 * 28 * 16)


def test_smart_resize_rule():
    assert smart_resize(480, 640) == (476, 644)
    h, w = smart_resize(2000, 3000, max_pixels=1280 * 28 * 28)
    assert h % 28 == 0 and w % 28 == 0 and h * w <= 1280 * 28 * 28
    assert smart_resize(10, 10) == (56, 56)
    with pytest.raises(ValueError, match="aspect"):
        smart_resize(2, 1000)


def test_patches_match_transformers_pil_processor():
    reference = transformers.Qwen2VLImageProcessorPil(min_pixels=56 * 56, max_pixels=28 * 28 * 16)
    ref = reference(images=[IMAGE], return_tensors="np")
    flat, grid = image_patches(IMAGE, max_pixels=28 * 28 * 16)
    assert list(grid) == ref["image_grid_thw"][0].tolist()
    assert flat.shape == ref["pixel_values"].shape
    # Same layout; values differ only by resampling rounding (PIL on uint8 vs float).
    assert np.abs(flat - ref["pixel_values"]).mean() < 0.02
    assert np.corrcoef(flat.ravel(), ref["pixel_values"].ravel())[0, 1] > 0.999


def test_round_trip_prompt_assembly_and_real_generation(vlm, checkpoint):
    reference = transformers.Qwen2_5_VLForConditionalGeneration.from_pretrained(checkpoint)
    assert all(
        torch.equal(a, b)
        for a, b in zip(reference.state_dict().values(), vlm.model.state_dict().values())
    )
    inputs = vlm.prepare("Rate it.", [IMAGE], system=SYSTEM_PROMPT)
    grid = inputs["image_grid_thw"][0].tolist()
    n_pad = int((inputs["input_ids"] == vlm.model.config.image_token_id).sum())
    assert n_pad == grid[0] * grid[1] * grid[2] // 4
    text = vlm.tokenizer.decode(inputs["input_ids"][0])
    assert text.startswith(
        f"<|im_start|>system\n{SYSTEM_PROMPT}<|im_end|>\n<|im_start|>user\n<|vision_start|>"
    )
    assert text.endswith("<|vision_end|>Rate it.<|im_end|>\n<|im_start|>assistant\n")
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        reply = vlm.generate_text("Rate it.", [IMAGE])
        times.append(time.perf_counter() - t0)
    print(f"Qwen2.5-VL tiny, 60x90 image, 8 new tokens: {np.round(np.array(times) * 1e3)} ms")
    assert isinstance(reply, str)
    # A random model does not write valid JSON: the adapter must say so, not return a default.
    with pytest.raises(VLMReplyError):
        vlm.ask_json("Rate it.", [IMAGE], VIEW_SCORE_SCHEMA)


def test_ask_json_decodes_only_new_tokens(vlm, monkeypatch):
    answer = {"visibility": 0.5, "grasp_suitability": 0.25, "occlusion": 0.0, "reason": "ok"}
    reply_ids = vlm.tokenizer(json.dumps(answer) + "<|im_end|>", return_tensors="pt")["input_ids"]

    def generate(input_ids, **kwargs):
        assert kwargs["do_sample"] is False and kwargs["max_new_tokens"] == 8
        assert kwargs["pixel_values"].shape[0] == int(kwargs["image_grid_thw"].prod())
        return torch.cat([input_ids, reply_ids], dim=1)

    monkeypatch.setattr(vlm.model, "generate", generate)
    assert vlm.ask_json("Rate it.", [IMAGE], VIEW_SCORE_SCHEMA) == answer


def test_missing_model_path_is_refused():
    from graspview.perception.vlm.transformers_vlm import create

    with pytest.raises(ValueError, match="needs model_path"):
        create()


def test_missing_transformers_names_the_vlm_extra(monkeypatch, checkpoint):
    import sys

    from graspview.errors import MissingExtraError

    monkeypatch.setitem(sys.modules, "transformers", None)  # makes `import transformers` fail
    with pytest.raises(MissingExtraError) as info:
        TransformersVLM(checkpoint, device="cpu")
    assert info.value.extra == "vlm" and "graspview[vlm]" in str(info.value)

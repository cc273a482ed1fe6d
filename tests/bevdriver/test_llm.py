"""Corpus, BPE tokenizer, the tiny Llama, its pre-training and its HF folder round trip, LoRA."""

from __future__ import annotations

import pytest
import torch

from bevdriver.config import LLMConfig
from bevdriver.llm import (apply_lora, build_corpus, build_tiny_llm, decoder_of, load_llm_folder, pretrain_tiny_llm,
                           save_llm, train_tokenizer)
from bevdriver.text import default_tokenizer

SMALL = LLMConfig(hidden=64, layers=2, heads=2, kv_heads=2, intermediate=128, vocab_size=1024, max_positions=128)


@pytest.fixture(scope="module")
def corpus() -> list[str]:
    return build_corpus(seed=0, n_routes=200)


def test_corpus_covers_the_instruction_vocabulary(corpus):
    from langauto import language as L

    text = set(corpus)
    for paraphrases in L.NOTICES.values():
        assert set(paraphrases) <= text
    assert "Turn left." in text and "Take the second exit at the roundabout." in text
    assert any(s.startswith("In 40 metres, ") for s in corpus) and any("metres long:" in s for s in corpus)
    assert build_corpus(seed=0, n_routes=200) == corpus


def test_tokenizer_round_trip_and_determinism(corpus):
    tok = train_tokenizer(corpus, 1024)
    assert tok.get_vocab() == train_tokenizer(corpus, 1024).get_vocab()
    for s in corpus[::97] + ["Über 3,5 km: drive ~freely! 🚗"]:
        ids = tok(s).input_ids
        assert ids[0] == tok.bos_token_id and tok.decode(ids, skip_special_tokens=True) == s
    assert len(tok("At the next traffic light, please turn left.").input_ids) < 14  # merges learnt the words
    batch = tok(["Go.", "Please turn left at the next opportunity."], padding=True)
    assert batch["input_ids"][0][0] == tok.pad_token_id and batch["attention_mask"][0][0] == 0  # left padding


def test_pretraining_is_deterministic_and_learns(corpus):
    tok = default_tokenizer(1024)
    losses = []
    for _ in range(2):
        torch.manual_seed(0)
        model = build_tiny_llm(SMALL, tok)
        losses.append(pretrain_tiny_llm(model, tok, corpus, steps=12, seed=3, batch_size=8, lr=1e-2))
    assert losses[0] == losses[1]
    assert losses[0][-1] < 0.8 * losses[0][0]


def test_folder_round_trip(tmp_path, corpus):
    tok = default_tokenizer(1024)
    torch.manual_seed(1)
    model = build_tiny_llm(SMALL, tok).eval()
    save_llm(model, tok, tmp_path / "tiny")
    loaded, tok2 = load_llm_folder(tmp_path / "tiny")
    text = "In 25 metres, please change to the left lane."
    assert tok2(text).input_ids == tok(text).input_ids and tok2.padding_side == "left"
    ids = torch.tensor([tok(text).input_ids])
    with torch.no_grad():
        assert torch.equal(model(ids).logits, loaded(ids).logits)
    assert type(decoder_of(loaded)).__name__ == "LlamaModel"
    save_llm(apply_lora(loaded, SMALL), tok, tmp_path / "base")  # a LoRA-wrapped model saves its plain base
    base, _ = load_llm_folder(tmp_path / "base")
    with torch.no_grad():
        assert torch.equal(model(ids).logits, base(ids).logits)


def test_lora_only_adapters_trainable():
    torch.manual_seed(0)
    peft_model = apply_lora(build_tiny_llm(SMALL, default_tokenizer(1024)), SMALL)
    trainable = [n for n, p in peft_model.named_parameters() if p.requires_grad]
    assert trainable and all("lora_" in n for n in trainable)
    assert {n.split(".")[-4] for n in trainable} == {"q_proj", "v_proj"}
    n = sum(p.numel() for p in peft_model.parameters() if p.requires_grad)
    assert n == SMALL.layers * 2 * SMALL.lora_r * (64 + 64)  # A (r x in) + B (out x r) per target
    assert peft_model.peft_config["default"].lora_alpha == 32 and peft_model.peft_config["default"].lora_dropout == 0.05

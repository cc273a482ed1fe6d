"""The Q-Former: MiniLM init really copies the wheel's weights, shapes, text conditioning, padding."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from safetensors.torch import load_file

from bevdriver.config import TINY
from bevdriver.qformer import BEVQFormer, minilm_dir


@pytest.fixture(scope="module")
def qformer() -> BEVQFormer:
    torch.manual_seed(0)
    return BEVQFormer(TINY.qformer, encoder_dim=128).eval()


def test_minilm_wheel_is_a_bert_encoder():
    folder = minilm_dir()
    assert {"model.safetensors", "vocab.txt", "tokenizer.json", "config.json"} <= {p.name for p in folder.iterdir()}
    state = load_file(str(folder / "model.safetensors"))
    assert state["embeddings.word_embeddings.weight"].shape == (30522, 384)
    assert "encoder.layer.5.output.dense.weight" in state and "encoder.layer.6.output.dense.weight" not in state


def test_init_copies_minilm_weights(qformer):
    state = load_file(str(minilm_dir() / "model.safetensors"))
    own = qformer.bert.state_dict()
    assert torch.equal(own["embeddings.word_embeddings.weight"], state["embeddings.word_embeddings.weight"])
    assert torch.equal(own["encoder.layer.3.attention.attention.query.weight"],
                       state["encoder.layer.3.attention.self.query.weight"])
    assert torch.equal(own["encoder.layer.3.output_query.dense.weight"], state["encoder.layer.3.output.dense.weight"])
    assert torch.equal(own["encoder.layer.3.intermediate.dense.bias"], state["encoder.layer.3.intermediate.dense.bias"])
    folded = state["embeddings.position_embeddings.weight"] + state["embeddings.token_type_embeddings.weight"][0]
    assert torch.equal(own["embeddings.position_embeddings.weight"], folded)
    assert not any("crossattention" in k for k in qformer.copied)  # new, as in BLIP-2
    assert [k for k in own if "crossattention.attention.key.weight" in k] == [
        f"encoder.layer.{i}.crossattention.attention.key.weight" for i in (0, 2)]
    random = BEVQFormer(dataclasses.replace(TINY.qformer, init="random"), encoder_dim=128)
    assert random.copied == [] and not torch.equal(random.bert.embeddings.word_embeddings.weight,
                                                   own["embeddings.word_embeddings.weight"])


def test_tokenizer_is_bert_wordpiece(qformer):
    ids, mask = qformer.tokenize(["At the next traffic light, please turn left."])
    tokens = qformer.tokenizer.convert_ids_to_tokens(ids[0])
    assert tokens[0] == "[CLS]" and tokens[-1] == "[SEP]" and "traffic" in tokens and mask.all()


def test_shapes_conditioning_and_padding(qformer):
    bev = torch.randn(2, 27, 128)
    ids, mask = qformer.tokenize(["Turn left.", "At the next T-junction, please go straight."])
    with torch.no_grad():
        out = qformer(bev, ids, mask)
        assert out.shape == (2, 4, 384)
        alone = qformer(bev[:1], *qformer.tokenize(["Turn left."]))
        other = qformer(bev[:1], *qformer.tokenize(["Turn right."]))
        other_bev = qformer(torch.randn(1, 27, 128), *qformer.tokenize(["Turn left."]))
    assert torch.allclose(out[0], alone[0], atol=1e-5)  # padding the text does not change the queries
    assert (other - alone).abs().max() > 1e-3  # the instruction conditions the queries
    assert (other_bev - alone).abs().max() > 1e-3  # and so do the BEV tokens

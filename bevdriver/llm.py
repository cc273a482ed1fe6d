"""The LLM: any local Hugging Face causal-LM folder, or a Llama our own code builds; LoRA via peft.

- ``LLMConfig.path`` set: ``AutoModelForCausalLM.from_pretrained(path, local_files_only=True)`` and the
  folder's tokenizer. Nothing is ever downloaded.
- ``path`` None: a randomly initialised ``LlamaForCausalLM`` of the config's sizes (tiny: 4 x 256;
  paper: Llama-7B's 32 x 4096, for timing only) with the byte-level BPE of :mod:`bevdriver.text`.

The tiny LLM "as a folder" like any other: :func:`make_tiny_llm_folder` trains the tokenizer on
:func:`build_corpus`, builds the model, pre-trains it briefly as a causal LM on the same corpus
(:func:`pretrain_tiny_llm`, deterministic on CPU) and ``save_pretrained``-s both; point
``llm.path`` at the result. ``python -m bevdriver.llm OUT [--steps N]`` does it from the shell.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

from bevdriver.config import LLMConfig
from bevdriver.text import build_corpus, default_tokenizer, train_tokenizer

__all__ = ["build_corpus", "train_tokenizer", "build_tiny_llm", "pretrain_tiny_llm", "save_llm", "load_llm_folder",
           "make_tiny_llm_folder", "load_llm", "apply_lora", "decoder_of"]

DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}


def build_tiny_llm(cfg: LLMConfig, tokenizer):
    """A random ``LlamaForCausalLM`` of ``cfg``'s sizes; its vocabulary is max(cfg.vocab_size, len(tokenizer))."""
    from transformers import LlamaConfig, LlamaForCausalLM

    lcfg = LlamaConfig(vocab_size=max(cfg.vocab_size, len(tokenizer)), hidden_size=cfg.hidden,
                       intermediate_size=cfg.intermediate, num_hidden_layers=cfg.layers,
                       num_attention_heads=cfg.heads, num_key_value_heads=cfg.kv_heads,
                       max_position_embeddings=cfg.max_positions, tie_word_embeddings=cfg.tie_embeddings,
                       pad_token_id=tokenizer.pad_token_id, bos_token_id=tokenizer.bos_token_id,
                       eos_token_id=tokenizer.eos_token_id)
    lcfg._attn_implementation = "sdpa"
    return LlamaForCausalLM(lcfg).to(DTYPES[cfg.dtype])


def pretrain_tiny_llm(model, tokenizer, corpus: list[str], steps: int = 300, seed: int = 0, batch_size: int = 16,
                      lr: float = 3e-3) -> list[float]:
    """Next-token pre-training on ``corpus`` (AdamW, cosine decay); returns the per-step losses.
    Deterministic on CPU for a given seed (batches drawn from a seeded generator)."""
    gen = torch.Generator().manual_seed(seed)
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=0.01)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, max(steps, 1))
    model.train()
    losses = []
    for _ in range(steps):
        idx = torch.randint(len(corpus), (batch_size,), generator=gen).tolist()
        enc = tokenizer([corpus[i] + tokenizer.eos_token for i in idx], padding=True, return_tensors="pt")
        labels = enc["input_ids"].masked_fill(enc["attention_mask"] == 0, -100)  # (B, L) no loss on pads
        loss = model(input_ids=enc["input_ids"], attention_mask=enc["attention_mask"], labels=labels).loss
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        losses.append(loss.item())
    model.eval()
    return losses


def save_llm(model, tokenizer, folder: str | Path, half: bool = False) -> Path:
    """``save_pretrained`` model and tokenizer into ``folder`` (a local HF folder like any other).
    A peft-wrapped model saves its BASE weights under their plain names (adapters left out, not merged).
    ``half``: floating-point weights in float16 on disk (they load as the config's dtype)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    base = model.get_base_model() if hasattr(model, "get_base_model") else model
    state = {k.replace(".base_layer.", "."): v for k, v in base.state_dict().items() if "lora_" not in k}
    if half:
        state = {k: v.half() if v.is_floating_point() else v for k, v in state.items()}
    base.save_pretrained(folder, state_dict=state)
    tokenizer.save_pretrained(folder)
    return folder


def load_llm_folder(folder: str | Path, dtype: str = "float32"):
    """(model, tokenizer) from a local HF causal-LM folder, offline; the tokenizer pads on the left."""
    from transformers import AutoModelForCausalLM, AutoTokenizer

    tokenizer = AutoTokenizer.from_pretrained(str(folder), local_files_only=True)
    tokenizer.padding_side = "left"
    if tokenizer.pad_token is None:  # Llama's own tokenizers have none
        tokenizer.pad_token = tokenizer.unk_token or tokenizer.eos_token
    model = AutoModelForCausalLM.from_pretrained(str(folder), local_files_only=True, dtype=DTYPES[dtype])
    return model.eval(), tokenizer


def make_tiny_llm_folder(folder: str | Path, cfg: LLMConfig = LLMConfig(), steps: int = 300, seed: int = 0) -> Path:
    """Corpus -> BPE tokenizer -> tiny Llama -> causal-LM pre-training -> ``folder`` (HF format), with
    ``pretrain_log.jsonl`` (the loss of every step) and ``pretrain.json`` (what made it)."""
    import json

    corpus = build_corpus(seed)
    tokenizer = train_tokenizer(corpus, cfg.vocab_size)
    torch.manual_seed(seed)
    model = build_tiny_llm(cfg, tokenizer)
    losses = pretrain_tiny_llm(model, tokenizer, corpus, steps, seed)
    folder = save_llm(model, tokenizer, folder)
    (folder / "pretrain_log.jsonl").write_text("".join(json.dumps({"step": k + 1, "loss": round(v, 5)}) + "\n"
                                                       for k, v in enumerate(losses)))
    (folder / "pretrain.json").write_text(json.dumps({"steps": steps, "seed": seed, "corpus_lines": len(corpus),
                                                      "command": f"bevdriver build-llm {folder} --steps {steps} "
                                                                 f"--seed {seed}"}, indent=1))
    return folder


def apply_lora(model, cfg: LLMConfig):
    """``peft.get_peft_model`` with the config's LoRA: only the adapters stay trainable in the LLM."""
    from peft import LoraConfig, get_peft_model

    return get_peft_model(model, LoraConfig(r=cfg.lora_r, lora_alpha=cfg.lora_alpha, lora_dropout=cfg.lora_dropout,
                                            target_modules=list(cfg.lora_targets), bias="none"))


def load_llm(cfg: LLMConfig, lora_seed: int | None = None):
    """(causal LM, possibly LoRA-wrapped; tokenizer) for ``cfg``. ``lora_seed``: seed the adapters' init
    on their own (so it does not depend on how the base model was made)."""
    if cfg.path:
        model, tokenizer = load_llm_folder(cfg.path, cfg.dtype)
    else:
        tokenizer = default_tokenizer(cfg.vocab_size)
        model = build_tiny_llm(cfg, tokenizer)
    if cfg.lora and lora_seed is not None:
        torch.manual_seed(lora_seed)
    return (apply_lora(model, cfg) if cfg.lora else model), tokenizer


def decoder_of(model):
    """The transformer body (LlamaModel & co.) under a causal LM or its peft wrapper: hidden states
    without the vocabulary projection."""
    base = model.get_base_model() if hasattr(model, "get_base_model") else model
    return base.get_decoder()


def main(argv: list[str] | None = None) -> int:
    from langauto.errors import guarded

    return guarded(_main, argv)


def _main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="python -m bevdriver.llm", description="Build the tiny LLM as a local HF folder.",
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("out", help="folder to write (config.json, model.safetensors, tokenizer files)")
    p.add_argument("--steps", type=int, default=300, help="causal-LM pre-training steps on the corpus")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    out = Path(a.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: exists and is not a folder")
    print(make_tiny_llm_folder(a.out, steps=a.steps, seed=a.seed))
    return 0


if __name__ == "__main__":
    sys.exit(main())

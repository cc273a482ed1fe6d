"""Text for the tiny LLM: a corpus from the benchmark's instruction vocabulary, and a BPE tokenizer.

:func:`build_corpus` renders every paraphrase of every instruction family, notice and "other"
instruction in ``langauto.language`` over a grid of slot values (directions, manoeuvres, exit
ordinals, distances), then adds seeded route descriptions that chain several of them. The text is
the same vocabulary the harness shows at evaluation, so the tokenizer never meets unknown words there.
:func:`train_tokenizer` trains a byte-level BPE (``tokenizers``) on it and wraps it as a
``PreTrainedTokenizerFast`` that prepends ``<s>``; byte-level means any text round-trips.
"""

from __future__ import annotations

import functools
import itertools
import random
import string

SPECIAL_TOKENS = ("<pad>", "<s>", "</s>", "<unk>")
DISTANCES_M = (8, 10, 12, 15, 20, 25, 30, 40, 50, 60, 80, 100, 120, 150, 200, 250, 300, 400, 500)
_SLOT_VALUES = {
    "dir": ("left", "right"),
    "act": ("turn left", "turn right", "go straight"),
    "act2": ("turn left", "turn right", "go straight"),
    "n": ("first", "second", "third", "fourth"),
    "road": ("road", "highway"),
    "hw": ("enter", "leave"),
    "until": ("", " to the next intersection"),
    "x": DISTANCES_M,
    "y": (2, 5, 10, 15, 20),
}
_ROUTE_OPENERS = ("The route", "Your route", "This route", "The planned route", "Today's route")
_ROUTE_LINKS = (", then ", "; after that, ", ", and then ", ". Next, ", ". Then ")


def _slots(template: str) -> list[str]:
    return sorted({f for _, f, _, _ in string.Formatter().parse(template) if f})


def _render_all(template: str, rng: random.Random, cap: int) -> list[str]:
    """Render ``template`` over the slot grid (at most ``cap`` samples of it, drawn by ``rng``)."""
    from langauto import language as L

    names = [s.lower() for s in _slots(template)]
    names = list(dict.fromkeys(names))  # {Act} and {act} are one slot
    grids = [_SLOT_VALUES.get(n, tuple(range(1, 6))) for n in names]  # an unknown slot gets small numbers
    combos = list(itertools.product(*grids))
    if len(combos) > cap:
        combos = rng.sample(combos, cap)
    return [L.render(template, **dict(zip(names, c))) for c in combos]


def instruction_sentences(seed: int = 0, per_template: int = 24) -> list[str]:
    """Every paraphrase in ``langauto.language`` rendered over the slot grid (sorted, no duplicates)."""
    from langauto import language as L

    rng = random.Random(seed)
    out: set[str] = set()
    templates = [t for fam in L.TEMPLATES.values() for t in fam]
    templates += [t for fam in (*L.NOTICES.values(), *L.OTHER.values()) for t in fam]
    for t in templates:
        out.update(_render_all(t, rng, per_template))
    return sorted(out)


def route_description(rng: random.Random, sentences: list[str]) -> str:
    """One made-up route: its length, then two to five instructions chained in order."""
    length = rng.choice((80, 120, 150, 240, 320, 480, 650, 900, 1200))
    steps = [s.rstrip(".").lower() for s in rng.sample(sentences, rng.randint(2, 5))]
    text = steps[0]
    for s in steps[1:]:
        text += rng.choice(_ROUTE_LINKS) + s
    return f"{rng.choice(_ROUTE_OPENERS)} is {length} metres long: {text}."


def build_corpus(seed: int = 0, n_routes: int = 2000) -> list[str]:
    """Instruction sentences (all paraphrases) + ``n_routes`` route descriptions; deterministic in ``seed``."""
    sentences = instruction_sentences(seed)
    rng = random.Random(seed + 1)
    return sentences + [route_description(rng, sentences) for _ in range(n_routes)]


def train_tokenizer(corpus: list[str], vocab_size: int = 2048):
    """Byte-level BPE trained on ``corpus`` -> ``PreTrainedTokenizerFast`` (pad 0, bos 1, eos 2, unk 3;
    encodes with a leading ``<s>``). The vocabulary stops short of ``vocab_size`` when merges run out."""
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, processors, trainers
    from transformers import PreTrainedTokenizerFast

    tok = Tokenizer(models.BPE(unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    trainer = trainers.BpeTrainer(vocab_size=vocab_size, min_frequency=2, special_tokens=list(SPECIAL_TOKENS),
                                  initial_alphabet=pre_tokenizers.ByteLevel.alphabet(), show_progress=False)
    tok.train_from_iterator(corpus, trainer)
    tok.post_processor = processors.TemplateProcessing(single="<s> $A", pair="<s> $A <s> $B",
                                                       special_tokens=[("<s>", tok.token_to_id("<s>"))])
    return PreTrainedTokenizerFast(tokenizer_object=tok, pad_token="<pad>", bos_token="<s>", eos_token="</s>",
                                   unk_token="<unk>", padding_side="left", model_max_length=4096)


@functools.lru_cache(maxsize=4)
def default_tokenizer(vocab_size: int = 2048):
    """The tokenizer trained on ``build_corpus()`` (cached per process: about a second to train)."""
    return train_tokenizer(build_corpus(), vocab_size)

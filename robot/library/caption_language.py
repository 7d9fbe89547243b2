"""Which sentences the library's caption templates can produce, as one regular expression per family.

A held-out prompt (learn/evaluation/paraphrases.json) must not be a caption that the library can
generate, or the paraphrase test scores recall of a training caption. Comparing against the captions of
one built library is not enough: a template such as ``{subj} looks around {speed}`` yields a given
sentence only for some seeds. Here every template becomes a pattern whose slots are the finite
alternatives they can take:

- ``{subj}``, ``{poss}``, ``{refl}``: the subjects and their pronouns (base.SUBJECTS);
- ``{dur}``, ``{secs}``: :func:`base.duration_words` for every whole second the family's clips can last;
- ``{a|b|}``: the inline alternatives;
- any other slot: the union of the values the family's generator put into ``Spec.words`` over
  ``samples`` draws per defect setting (slot values are picked from short lists by parameter
  thresholds, so a few dozen draws see all of them).

Every sentence that some draw of a family's templates renders (for the vocabulary observed) matches the
family's pattern. The pattern is slightly looser than the templates: a space between two pieces may also be
missing or doubled (:func:`base.expand` tidies the spaces an empty optional slot leaves), so a check that no
prompt matches errs on the safe side.
"""

from __future__ import annotations

import re
from functools import cache

import numpy as np

from robotmdm.robot.library.base import FAMILIES, SUBJECTS, duration_words
from robotmdm.robot.motion import MOTION_FPS

_SLOT = re.compile(r"\{([^{}]*)\}")
_MARK = re.compile(r"\x00(\d+)\x00")


def _tidy(text: str) -> str:
    """base.expand's tidying: single spaces, no space before a comma or full stop, no edge commas."""
    text = re.sub(r"\s+", " ", text).strip()
    return re.sub(r" ([,.])", r"\1", text).strip(" ,")


def _alternation(options) -> str:
    return "(?:" + "|".join(sorted(options, key=len, reverse=True)) + ")"


def _escape(text: str) -> str:
    """A literal piece of a template or a filler; each space may vanish or repeat (expand() tidies them)."""
    return re.escape(text).replace(r"\ ", " *")


def template_regex(template: str, vocab: dict[str, set[str]], depth: int = 0) -> str:
    """A regex (string) of every rendering of ``template``; ``vocab``: slot name -> its possible fillers.

    Slots are replaced innermost first, as :func:`base.expand` fills them; a filler may hold slots of its
    own (``"{poss} left arm"``), expanded the same way. A slot missing from ``vocab`` raises KeyError
    (the template names a word its generator never sets)."""
    if depth > 8:
        raise ValueError(f"caption slots nest more than 8 deep in {template!r}")
    fragments: list[str] = []

    def lit(text: str) -> str:  # literal text with fragment marks put back
        parts = _MARK.split(text)
        return "".join(fragments[int(p)] if i % 2 else _escape(p) for i, p in enumerate(parts))

    text = template
    while (m := _SLOT.search(text)) is not None:
        body = m.group(1)
        if "|" in body:
            fragment = _alternation(lit(a) for a in body.split("|"))
        else:
            fragment = _alternation(template_regex(v, vocab, depth + 1) for v in vocab[body])
        fragments.append(fragment)
        text = text[: m.start()] + f"\x00{len(fragments) - 1}\x00" + text[m.end() :]
    return lit(text)


def family_vocab(family: str, samples: int = 160, seed: int = 0) -> dict[str, set[str]]:
    """Slot name -> every filler seen for ``family`` over ``samples`` generator draws per defect setting."""
    fam = FAMILIES[family]
    vocab: dict[str, set[str]] = {
        "subj": {s for s, _, _ in SUBJECTS},
        "poss": {p for _, p, _ in SUBJECTS},
        "refl": {r for _, _, r in SUBJECTS},
    }
    lo_s, hi_s = int(np.floor(fam.min_duration)), int(np.ceil(fam.max_duration))
    for secs in range(max(lo_s, 1), hi_s + 1):
        for key, values in duration_words(float(secs)).items():
            vocab.setdefault(key, set()).update(values)
        # the vague words switch at 4 s and 7 s: also a duration just below each whole second
        for key, values in duration_words(secs - 0.01).items():
            vocab.setdefault(key, set()).update(values)
    rng = np.random.default_rng([seed, 7919])
    for defective in (False, True) if fam.can_be_defective else (False,):
        for _ in range(samples):
            duration = float(rng.uniform(fam.min_duration, fam.max_duration))
            t = np.arange(int(round(duration * MOTION_FPS))) / MOTION_FPS
            spec = fam.generate(rng, t, defective)
            for key, value in spec.words.items():
                vocab.setdefault(key, set()).update([value] if isinstance(value, str) else value)
    return vocab


@cache
def family_caption_pattern(family: str, samples: int = 160, seed: int = 0) -> re.Pattern:
    """One compiled pattern matching every caption ``family``'s templates can render."""
    vocab = family_vocab(family, samples, seed)
    templates = [t for temps in FAMILIES[family].templates.values() for t in temps]
    # expand() strips edge spaces and commas after filling: allow them around the whole rendering.
    return re.compile("[ ,]*" + _alternation(template_regex(t, vocab) for t in templates) + "[ ,]*")


def families_that_can_caption(text: str, samples: int = 160) -> list[str]:
    """The families whose templates can render ``text`` exactly (compared after expand()'s tidying)."""
    text = _tidy(text)
    return [name for name in FAMILIES if family_caption_pattern(name, samples).fullmatch(text)]

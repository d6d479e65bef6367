"""Free text -> the training format T = "right <category> <part>, left <category> <part>"
(DHAGrasp Sec. V-B1, where an LLM does this step).

:class:`TemplateParser` is a deterministic stand-in for the LLM: it finds the category and parts
of a :class:`Vocabulary` (the data's categories and part names plus synonyms) and which hand each
part goes to from the words right / left / both and the order of the sentence. Anything with a
``__call__(text) -> Affordance`` (e.g. an LLM client) can replace it in :class:`Text2Dir`.

Hand words attach to the next part named ("right hand on the lid"), or to the previous one when
they follow "with", "using", "in" or "by" ("the lid with the right hand", never back past an
earlier hand word); a hand word right after
another ("right and left hands") goes with it; "both" / "two hands" means right and left. A single
part with no hand word goes to both hands; one hand left without a part takes the part no hand
claimed ("right hand on the lid, hold the body").
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Mapping, Protocol


class ParseError(ValueError):
    """Text that cannot be put into the template; the message says what is understood."""


@dataclass(frozen=True)
class Affordance:
    """One dual-hand affordance: the category and the part under each hand."""

    category: str
    right: str
    left: str

    @property
    def text(self) -> str:
        """The training format, as :func:`dhagrasp_warp.labels.grasp_label` writes it."""
        return f"right {self.category} {self.right}, left {self.category} {self.left}"


class TextParser(Protocol):
    def __call__(self, text: str) -> Affordance: ...


CATEGORY_SYNONYMS = {
    "bottle": ("flask", "jar"),
    "pistol": ("gun", "handgun", "revolver", "water gun"),
    "flashlight": ("torch", "flash light"),
    "hammer": ("mallet",),
    "headphones": ("headphone", "headset", "head phones", "earphones"),
    "lightbulb": ("light bulb", "bulb lamp", "lamp"),
    "lock": ("padlock", "pad lock"),
    "knife": ("blade knife", "dagger"),
    "USBstick": ("usb stick", "usb", "usb drive", "flash drive", "thumb drive", "memory stick", "pen drive"),
}
"""Category -> extra names (the category name itself is always understood)."""

PART_SYNONYMS = {
    "lid": ("cap", "top", "cover", "stopper"),
    "body": ("base", "main body", "middle", "casing", "case", "housing", "bottom"),
    "grip": ("handle", "butt", "stock"),
    "barrel": ("muzzle", "nozzle", "front"),
    "trigger": ("trigger guard",),
    "head": ("front", "top", "lens", "face"),
    "handle": ("shaft", "grip", "haft", "hilt", "bottom"),
    "headband": ("band", "head band", "strap", "top", "bridge"),
    "left_cup": ("left cup", "left ear cup", "left earcup", "left earpiece", "left ear"),
    "right_cup": ("right cup", "right ear cup", "right earcup", "right earpiece", "right ear"),
    "bulb": ("glass", "globe", "top"),
    "base": ("screw", "socket", "thread", "cap", "bottom"),
    "shackle": ("loop", "hook", "ring", "top", "arch"),
    "blade": ("edge", "cutting edge", "tip", "front"),
    "connector": ("plug", "tip", "port", "usb end", "metal end", "front"),
}
"""Part name -> extra names, within every category that has that part (a category's own part
names win over synonyms; the first category part a synonym names wins)."""

RIGHT_WORDS = ("right", "right hand", "righthand", "rh")
LEFT_WORDS = ("left", "left hand", "lefthand", "lh")
BOTH_WORDS = ("both", "both hands", "two hands", "either hand", "each hand", "2 hands", "bimanual")
BACKWARD = ("with", "using", "in", "by", "via")
SKIP = ("the", "a", "an", "your", "my", "his", "her", "their", "its", "of", "hand", "hands", "and", "or")


def _words(text: str) -> list[str]:
    """Lower-case singular words; clause marks (, ; : . ! ?) kept as ","."""
    spaced = re.sub(r"[,;:.!?]+", " , ", text.lower().replace("_", " "))
    return [_singular(w) for w in re.sub(r"[^0-9a-z,]+", " ", spaced).split()]


def _singular(word: str) -> str:
    return word[:-1] if len(word) > 3 and word.endswith("s") and not word.endswith("ss") else word


@dataclass(frozen=True)
class Vocabulary:
    """Categories and their part names (as in the data) with the synonyms understood for them."""

    parts: Mapping[str, tuple[str, ...]]
    category_synonyms: Mapping[str, tuple[str, ...]] = field(default_factory=lambda: CATEGORY_SYNONYMS)
    part_synonyms: Mapping[str, tuple[str, ...]] = field(default_factory=lambda: PART_SYNONYMS)

    @classmethod
    def demo(cls) -> Vocabulary:
        """The nine categories of :mod:`dhagrasp_warp.demo` (DualHands-Sem's)."""
        from ..demo import PARTS

        return cls(dict(PARTS))

    def category_phrases(self) -> dict[tuple[str, ...], str]:
        out = {}
        for cat in self.parts:
            for name in (cat, *self.category_synonyms.get(cat, ())):
                out.setdefault(tuple(_words(name)), cat)
        return out

    def part_phrases(self, category: str) -> dict[tuple[str, ...], str]:
        own = {tuple(_words(p)): p for p in self.parts[category]}
        for p in self.parts[category]:
            for name in self.part_synonyms.get(p, ()):
                own.setdefault(tuple(_words(name)), p)
        return own

    def describe(self) -> str:
        return "; ".join(f"{c}: {', '.join(p)}" for c, p in self.parts.items())


def _find(words: list[str], phrases: dict[tuple[str, ...], str], taken: set[int]) -> list[tuple[int, int, str]]:
    """Greedy longest-first matches (start, end, value) of ``phrases`` in ``words`` avoiding ``taken``."""
    hits = []
    for phrase in sorted(phrases, key=len, reverse=True):
        n = len(phrase)
        for i in range(len(words) - n + 1):
            span = set(range(i, i + n))
            if tuple(words[i:i + n]) == phrase and not span & taken:
                hits.append((i, i + n, phrases[phrase]))
                taken |= span
    return sorted(hits)


class TemplateParser:
    """Deterministic :class:`TextParser` over a :class:`Vocabulary` (see the module doc)."""

    def __init__(self, vocabulary: Vocabulary | None = None):
        self.vocabulary = vocabulary or Vocabulary.demo()

    def _fail(self, text: str, problem: str) -> ParseError:
        return ParseError(f"cannot parse {text!r}: {problem}. Understood categories and parts: "
                          f"{self.vocabulary.describe()}; hands: right, left, both; "
                          f"template: 'right <category> <part>, left <category> <part>'")

    def __call__(self, text: str) -> Affordance:
        if not isinstance(text, str) or not text.strip():
            raise self._fail(str(text), "empty text")
        words = _words(text)
        named = _find(words, self.vocabulary.category_phrases(), set())
        categories = {c for _, _, c in named}
        known = Vocabulary({c: () for c in self.vocabulary.category_synonyms if c not in self.vocabulary.parts},
                           self.vocabulary.category_synonyms)
        other = sorted({c for _, _, c in _find(words, known.category_phrases(), set())} - categories)
        if other:
            raise self._fail(text, f"it names {', '.join(other)}, not a category of this vocabulary")
        if len(categories) > 1:
            raise self._fail(text, f"it names several categories ({', '.join(sorted(categories))})")
        candidates = sorted(categories) or list(self.vocabulary.parts)
        in_names = {i for s, e, _ in named for i in range(s, e)}
        found = {c: _find(words, self.vocabulary.part_phrases(c), set(in_names)) for c in candidates}
        best = max(len(h) for h in found.values())
        if best == 0:
            raise self._fail(text, "it names no object part")
        fits = [c for c in candidates if len(found[c]) == best]
        if len(fits) > 1:
            raise self._fail(text, f"the parts fit several categories ({', '.join(fits)}); name the object")
        category = fits[0]
        parts = found[category]
        taken = in_names | {i for s, e, _ in parts for i in range(s, e)}
        return self._assign(text, words, taken, parts, category)

    def _assign(self, text, words, taken, parts, category) -> Affordance:
        hands = [(s, e, side) for s, e, side in _find(
            words, {**{tuple(_words(w)): ("right",) for w in RIGHT_WORDS},
                    **{tuple(_words(w)): ("left",) for w in LEFT_WORDS},
                    **{tuple(_words(w)): ("right", "left") for w in BOTH_WORDS}}, taken)]
        claim: dict[str, set[int]] = {"right": set(), "left": set()}
        if not hands:
            if len(parts) > 1:
                raise self._fail(text, f"it names {len(parts)} parts but no hand (say which is right / left)")
            claim = {"right": {0}, "left": {0}}
        previous = None
        for s, e, sides in hands:
            before = [w for w in words[max(0, s - 3):s] if w not in SKIP[:-2]]
            after_hand = previous is not None and all(w in SKIP for w in words[previous[1]:s])
            if after_hand:
                target = previous[2]
            else:
                since = previous[1] if previous is not None else 0  # not back past another hand
                back = [k for k, (ps, _, _) in enumerate(parts) if since <= ps < s]
                ahead = [k for k, (ps, _, _) in enumerate(parts) if ps >= e]
                use_back = bool(before) and before[-1] in BACKWARD and back
                target = back[-1] if use_back else (ahead[0] if ahead else (back[-1] if back else None))
            if target is None:
                raise self._fail(text, "a hand is named but no part for it")
            for side in sides:
                claim[side].add(target)
            previous = (s, e, target)
        free = set(range(len(parts))) - claim["right"] - claim["left"]
        for side in ("right", "left"):
            if not claim[side] and len(free) == 1:
                claim[side] = set(free)
                free.clear()
        for side in ("right", "left"):
            names = sorted({parts[k][2] for k in claim[side]})
            if len(names) != 1:
                raise self._fail(text, f"the {side} hand gets {'no part' if not names else ' and '.join(names)}")
        if free:
            raise self._fail(text, f"no hand for {', '.join(parts[k][2] for k in sorted(free))}")
        pick = {side: parts[next(iter(claim[side]))][2] for side in claim}
        return Affordance(category, pick["right"], pick["left"])


def parse_text(text: str, vocabulary: Vocabulary | None = None) -> str:
    """``text`` of any wording -> "right <category> <part>, left <category> <part>" (raises ParseError)."""
    return TemplateParser(vocabulary)(text).text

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
                # with no part ahead, fall back on an earlier part only if no other hand has it
                # ("right hand for the cap and the left for the rest of the bottle": no part)
                others = set().union(*(claim[o] for o in ("right", "left") if o not in sides))
                spare = [k for k in back if k not in others]
                target = back[-1] if use_back else (ahead[0] if ahead else (spare[-1] if spare else None))
            if target is None:
                if not (set(range(len(parts))) - {k for c in claim.values() for k in c}) and previous is not None:
                    previous = (s, e, None)
                    continue  # every part has its hand already: this hand gets none (see below)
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

    def fill(self, text: str) -> Instruction:
        """Free wording for a sentence encoder: the template when the whole text fits it, else the
        text's clauses as written with each hand's clause replaced by ``"<hand> <category> <part>"``
        where the parser finds exactly one part in it (the fields it could fill are set, the rest
        None). Raises ParseError only for empty text."""
        try:
            return Instruction.of(self(text))
        except ParseError:
            if not isinstance(text, str) or not text.strip():
                raise
        vocab = self.vocabulary
        named = {c for _, _, c in _find(_words(text), vocab.category_phrases(), set())}
        category = next(iter(named)) if len(named) == 1 else None
        shared, right, left = hand_clauses(text)
        sides = {"right": right, "left": left}
        found: dict[str, str | None] = {}
        for side, clauses in sides.items():
            words = _words(" , ".join(clauses))
            taken = {i for s, e, _ in _find(words, vocab.category_phrases(), set()) for i in range(s, e)}
            hits = {(c, p) for c in ([category] if category else list(vocab.parts))
                    for _, _, p in _find(words, vocab.part_phrases(c), set(taken))} if clauses else set()
            cats = {c for c, _ in hits}
            if len(cats) == 1 and len({p for _, p in hits}) == 1 and category in (None, *cats):
                category, found[side] = next(iter(cats)), next(iter(hits))[1]
            else:
                found[side] = None
        pieces = list(shared)
        for side, clauses in sides.items():
            if found[side] and category:
                pieces.append(f"{side} {category} {found[side]}")
            elif clauses:
                pieces.append(" ".join(clauses))
        return Instruction(", ".join(pieces) if sides["right"] or sides["left"] else text.strip(),
                           category, found["right"], found["left"], False)


@dataclass(frozen=True)
class Instruction:
    """What Text2Dir conditions on: ``text`` goes to the text encoder; ``category`` / ``right`` /
    ``left`` are the template's fields where the parser found them (None elsewhere). ``parsed``:
    the whole instruction fitted the template (then ``text`` is the template itself)."""

    text: str
    category: str | None
    right: str | None
    left: str | None
    parsed: bool

    @classmethod
    def of(cls, affordance: Affordance) -> Instruction:
        return cls(affordance.text, affordance.category, affordance.right, affordance.left, True)


_SPLIT = re.compile(r"[,;:.!?]+|\b(?:and|while|whereas|but|then)\b", re.IGNORECASE)
_NOT_HAND_AFTER = ("cup", "ear", "earcup", "earpiece", "side")  # "left cup" is a part, not a hand


def _hands_of(clause: str) -> set[str]:
    words = _words(clause)
    sides = set()
    for i, w in enumerate(words):
        if i + 1 < len(words) and words[i + 1] in _NOT_HAND_AFTER:
            continue
        if w in ("right", "righthand", "rh"):
            sides.add("right")
        elif w in ("left", "lefthand", "lh"):
            sides.add("left")
        elif w in ("both", "bimanual") or (w in ("two", "2", "each", "either") and words[i + 1:i + 2] == ["hand"]):
            sides |= {"right", "left"}
    return sides


def hand_clauses(text: str) -> tuple[list[str], list[str], list[str]]:
    """``text`` cut into clauses (at , ; : . ! ? and the words and / while / whereas / but / then)
    as (shared, right, left): a clause naming only the right (left) hand is the right (left) hand's,
    one naming both hands or none is shared. A clause that is only hand words ("right and left
    hands ...") joins the next one. Clauses keep their wording."""
    pieces = [c.strip() for c in _SPLIT.split(text) if c and c.strip()]
    merged: list[str] = []
    for c in pieces:
        if merged and not [w for w in _words(merged[-1]) if w not in SKIP and _hands_of(w) == set()]:
            merged[-1] = f"{merged[-1]} and {c}"
        else:
            merged.append(c)
    shared, right, left = [], [], []
    for c in merged:
        sides = _hands_of(c)
        (right if sides == {"right"} else left if sides == {"left"} else shared).append(c)
    return shared, right, left


def hand_views(text: str) -> tuple[str, str]:
    """(right view, left view) of ``text``: the shared clauses with the right (left) hand's own
    (see :func:`hand_clauses`); the whole text for a hand with no clause of its own. A sentence
    encoder embeds the two views apart, so which hand holds which part is not averaged away."""
    shared, right, left = hand_clauses(text)
    return (", ".join(shared + right) if right else text), (", ".join(shared + left) if left else text)


def parse_text(text: str, vocabulary: Vocabulary | None = None) -> str:
    """``text`` of any wording -> "right <category> <part>, left <category> <part>" (raises ParseError)."""
    return TemplateParser(vocabulary)(text).text

"""Words of the pretraining captions: training vocabulary and held-out paraphrases.

Training captions use one set of words and templates; the paraphrase evaluation uses synonyms
that never appear in any training caption ("crimson cube" for "red block"). Whether a
paraphrase is understood then rests on the frozen pretrained text encoder, which is the point
of locked-text tuning.
"""

from __future__ import annotations

# Held-out synonyms, used only in the paraphrase evaluation.
COLOUR_SYNONYMS: dict[str, str] = {
    "red": "crimson", "green": "emerald", "blue": "azure", "yellow": "golden",
    "orange": "tangerine", "purple": "violet", "pink": "rose", "white": "ivory",
    "black": "ebony", "gray": "silver", "brown": "chocolate", "cyan": "turquoise",
    "magenta": "fuchsia", "lime": "chartreuse", "navy": "indigo", "teal": "blue-green",
    "olive": "khaki", "maroon": "burgundy", "beige": "cream", "gold": "gilded",
}

# Training noun per category and its held-out synonym. Categories missing here use their own
# name for training and "object" + name for the paraphrase.
CATEGORY_NOUNS: dict[str, tuple[str, str]] = {
    "block": ("block", "cube"),
    "mug": ("mug", "coffee mug"),
    "cup": ("cup", "beaker"),
    "shoe": ("shoe", "sneaker"),
    "bottle": ("bottle", "flask"),
    "ball": ("ball", "sphere"),
    "can": ("can", "tin"),
    "plate": ("plate", "platter"),
}

SIZE_WORDS: dict[str, tuple[str, str]] = {
    "small": ("small", "tiny"),
    "medium": ("", ""),
    "large": ("large", "big"),
}

TEXTURE_WORDS: dict[str, tuple[str, str]] = {
    "plain": ("", ""),
    "checker": ("checkered", "chequered"),
    "stripes": ("striped", "banded"),
}

RELATION_WORDS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    # relation -> (training phrasings, held-out phrasings)
    "left": (("left of", "to the left of"), ("on the left side of", "leftward of")),
    "right": (("right of", "to the right of"), ("on the right side of", "rightward of")),
    "front": (("in front of",), ("nearer to the camera than", "ahead of")),
    "behind": (("behind",), ("farther from the camera than", "at the back of")),
    "near": (("next to", "near"), ("beside", "close to")),
}

# {a}, {b}, {c} are object phrases with their article ("an orange mug").
TRAIN_TEMPLATES: tuple[str, ...] = (
    "{a} {rel} {b}{rest}",
    "there is {a} {rel} {b}{rest}",
    "a photo of {a} {rel} {b}{rest}",
    "a scene with {a} {rel} {b}{rest}",
)
HELDOUT_TEMPLATES: tuple[str, ...] = (
    "an image showing {a} {rel} {b}{rest}",
    "I can see {a} {rel} {b}{rest}",
)
TRAIN_REST = ", and {c}"
HELDOUT_REST = ", plus {c}"

REGION_TEMPLATE_TRAIN = "the {obj}"
REGION_TEMPLATE_HELDOUT = "the {obj} over there"


def colour_word(colour: str, paraphrase: bool) -> str:
    return COLOUR_SYNONYMS.get(colour, colour) if paraphrase else colour


def category_word(category: str, paraphrase: bool) -> str:
    train, held = CATEGORY_NOUNS.get(category, (category, f"{category} object"))
    return held if paraphrase else train


def object_phrase(colour: str, category: str, size: str, texture: str,
                  paraphrase: bool = False) -> str:
    """'small red checkered block' (training words) or 'tiny crimson chequered cube'."""
    k = 1 if paraphrase else 0
    words = [SIZE_WORDS.get(size, (size, size))[k], colour_word(colour, paraphrase),
             TEXTURE_WORDS.get(texture, (texture, texture))[k], category_word(category, paraphrase)]
    return " ".join(w for w in words if w)


def with_article(phrase: str) -> str:
    return ("an " if phrase[:1] in "aeiou" else "a ") + phrase

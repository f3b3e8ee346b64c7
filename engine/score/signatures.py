"""How each function and option list of the score language is written: one table, in words.

The parser names the signature when a call goes wrong (``unexpected ')' in lfo(...)``), and
docs/score-language.md shows the same text (tests/test_score_docs.py keeps the two in step).
Upper-case words stand for what the composer writes; ``[...]`` is optional, ``...`` repeats.
"""

from __future__ import annotations

__all__ = ["SIGNATURES", "signature"]

#: Function or option-list keyword -> how a call of it is written.
SIGNATURES: dict[str, str] = {
    "ramp": "ramp(FROM -> TO [, START..END] [, curve=CURVE])",
    "env": "env(LEVEL @ TIME -> LEVEL @ TIME ... [, curve=CURVE])",
    "seq": "seq(VALUE, VALUE ... [, order=cycle|random|norepeat] [, every=event|TIME])",
    "uniform": "uniform(LO..HI [, every=event|TIME])",
    "gauss": "gauss(MEAN, DEVIATION [, every=event|TIME])",
    "brown": "brown(LO..HI [, step=STEP] [, start=START] [, every=event|TIME])",
    "lfo": "lfo(SHAPE, RATE, LO..HI [, phase=])",
    "midi": "midi cc NUMBER [ch NUMBER] -> LO..HI [curve CURVE] [default VALUE]",
    "interpolate": "interpolate(SOURCE, SOURCE, AMOUNT)",
    "extrapolate": "extrapolate(SOURCE, SOURCE, AMOUNT)",
    "offset": "offset(SOURCE, AMOUNT)",
    "delay": "delay(VALUE|SOURCE, TIME)",
    "cos": "cos(ANGLE)",
    "sin": "sin(ANGLE)",
    "window": "window FAMILY [(floor=, alpha=, sigma=)]",
    "target": "target(DESCRIPTOR=VALUE, ...)",
    "weights": "weights(DESCRIPTOR=VALUE, ...)",
    "takes": 'takes("TAKE", ...)',
}


def signature(keyword: str) -> str | None:
    """How ``keyword``'s call is written, or None if it is not a function of the language."""
    return SIGNATURES.get(keyword)

"""Sliced computations: long pure work written as a generator that yields between slices and returns its result.

A flight runs one through its clock (``Clock.run_steps``: between control cycles in real time, all at once in
lockstep); everything else drives it to its result with :func:`finish`.
"""

from __future__ import annotations

from typing import Generator, TypeVar

T = TypeVar("T")


def finish(steps: Generator[None, None, T]) -> T:
    """Drive a sliced computation to its result in one go."""
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value

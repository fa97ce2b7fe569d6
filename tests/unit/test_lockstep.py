"""The lockstep protocol's pure parts: the wire format and the held inputs."""

import pytest

from companion.lockstep import (Held, LockstepError, decode_done, decode_step, encode_done, encode_step, STEP,
                                DONE)


def test_step_and_done_round_trip():
    step = decode_step(encode_step(12.34, 5678, 90))
    assert (step.t_s, step.mavlink_sent, step.frames_sent) == (12.34, 5678, 90)
    assert decode_done(encode_done(12.34, 42)) == (12.34, 42)
    assert len(encode_step(0.0, 0, 0)) == STEP.size and len(encode_done(0.0, 0)) == DONE.size


def test_bad_magic_is_a_protocol_error():
    with pytest.raises(LockstepError, match="STEP magic"):
        decode_step(encode_done(1.0, 1) + b"\0" * (STEP.size - DONE.size))
    with pytest.raises(LockstepError, match="DONE magic"):
        decode_done(encode_step(1.0, 1, 1)[:DONE.size])


def test_held_inputs_are_released_in_arrival_order_up_to_the_count():
    delivered = []
    held = Held(delivered.append)
    for item in "abcde":
        held.put(item)
    held.release(2)
    assert delivered == ["a", "b"] and held.received == 5 and held.released == 2
    held.release(2)      # already released: nothing more
    assert delivered == ["a", "b"]
    held.release(10)     # more than arrived: everything that did
    assert delivered == list("abcde") and held.released == 5

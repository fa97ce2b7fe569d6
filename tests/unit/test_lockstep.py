"""The lockstep protocol's pure parts: the wire format, the held inputs and the counts either side waits on."""

import asyncio

import pytest

from companion.lockstep import (Held, LockstepError, Tally, decode_done, decode_step, encode_done, encode_step, STEP,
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


def test_a_tally_wakes_each_waiter_when_its_target_is_reached_and_times_out_otherwise():
    async def scenario():
        tally = Tally()
        assert await tally.reached(0, 0.01)                      # already there: no wait
        low = asyncio.create_task(tally.reached(2, 5.0))
        high = asyncio.create_task(tally.reached(3, 5.0))
        await asyncio.sleep(0)
        tally.add()
        await asyncio.sleep(0)
        assert not low.done() and not high.done()                # 1 of 2 and of 3: both still wait
        tally.add()
        assert await low and not high.done()                     # 2: only the first wakes
        tally.add(5)
        assert await high and tally.value == 7
        assert not await tally.reached(8, 0.01)                  # never reached: False after the timeout
        assert tally._waiters == []                              # and no waiter left behind
    asyncio.run(scenario())


def test_frames_waiting_for_their_attitude_let_the_step_settle():
    """An ArduPilot SITL sends its first camera frames before its first ATTITUDE: the flow node's frame waits for
    an attitude that only a later step brings, its one-slot mailbox is full and more frames are held behind it.
    Nothing can progress within the step, so it must settle (it spun the event loop for ever: a livelock of
    every ardrone2 flight on the camera in lockstep)."""
    import asyncio

    import numpy as np

    from companion.clock import SimClock
    from companion.flow.frames import Frame
    from companion.lockstep import HeldFrames, LockstepClient
    from companion.nodes.estimator import EstimatorNode
    from profiles import load_profile

    class Camera:
        async def frames(self):
            for k in range(4):
                yield Frame(k, 0.03 * k, np.zeros((240, 320), np.uint8))
            await asyncio.Event().wait()

    class Autopilot:   # no telemetry yet: what an ArduCopter has sent when its first frames arrive
        telemetry = asyncio.Queue()

        @staticmethod
        def why_missing(_quantity):
            return None

    async def scenario():
        clock, frames = SimClock(), HeldFrames(Camera())
        client = LockstepClient("tcp:127.0.0.1:9", clock, None, lambda: 0, None, frames)
        node = EstimatorNode(load_profile("ardrone2"), Autopilot(), clock, "flow", frames, lockstep=client)
        client.busy, client.wait_idle = node.busy, node.wait_idle   # as companion.app wires them
        tasks = [asyncio.create_task(frames.pump()), asyncio.create_task(node.flow_node.run())]
        for _ in range(20):
            await asyncio.sleep(0)
        frames.held.release(4)
        try:
            await asyncio.wait_for(client.settle(), timeout=2.0)
            return frames.pending, node.flow_node.awaiting_attitude
        finally:
            for task in tasks:
                task.cancel()

    pending, awaiting = asyncio.run(scenario())
    assert awaiting and pending >= 1   # the situation of the livelock, and settle returned

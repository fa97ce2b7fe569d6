import asyncio
import time

import pytest

from companion.clock import SLICE_BUDGET_S, RealClock, SimClock


def test_sim_clock_wakes_sleepers_in_time_order():
    async def scenario():
        clock, woke = SimClock(), []

        async def sleeper(name, t):
            await clock.sleep_until(t)
            woke.append((name, clock.now_s()))
        tasks = [asyncio.create_task(sleeper("late", 2.0)), asyncio.create_task(sleeper("early", 0.5))]
        await asyncio.sleep(0)
        await clock.advance_to(1.0)
        assert woke == [("early", 0.5)] and clock.now_s() == 1.0
        await clock.advance_to(3.0)
        await asyncio.gather(*tasks)
        assert woke == [("early", 0.5), ("late", 2.0)]
        with pytest.raises(ValueError):
            await clock.advance_to(2.0)
    asyncio.run(scenario())


def test_real_clock_is_monotonic():
    async def scenario():
        clock = RealClock()
        t0 = clock.now_s()
        await clock.sleep_until(t0 + 0.01)
        assert clock.now_s() >= t0 + 0.01
    asyncio.run(scenario())


def test_sim_clock_wait_for_answers_or_times_out_in_clock_time():
    async def scenario():
        clock = SimClock()
        answer = asyncio.get_running_loop().create_future()
        waiting = asyncio.create_task(clock.wait_for(answer, 1.0))
        await asyncio.sleep(0)
        await clock.advance_to(0.5)
        answer.set_result("ack")
        assert await waiting == "ack"

        never = asyncio.get_running_loop().create_future()
        waiting = asyncio.create_task(clock.wait_for(never, 1.0))
        await asyncio.sleep(0)
        await clock.advance_to(1.4)
        assert not waiting.done()          # 0.9 s of clock time waited: not yet
        await clock.advance_to(1.6)
        with pytest.raises(TimeoutError):
            await waiting
        assert never.cancelled()
    asyncio.run(scenario())


def test_sim_clock_settles_each_wakeup_before_the_next():
    """What a woken task starts (here: a follow-up task) runs before the next sleeper wakes."""
    async def scenario():
        clock, order = SimClock(), []

        async def chain(name, t):
            await clock.sleep_until(t)
            order.append(name)
            asyncio.get_running_loop().create_task(follow(name))

        async def follow(name):
            await asyncio.sleep(0)
            order.append(name + "-follow")

        async def settle():
            for _ in range(3):
                await asyncio.sleep(0)
        tasks = [asyncio.create_task(chain("a", 0.1)), asyncio.create_task(chain("b", 0.2))]
        await asyncio.sleep(0)
        await clock.advance_to(1.0, settle=settle)
        await asyncio.gather(*tasks)
        assert order == ["a", "a-follow", "b", "b-follow"]
    asyncio.run(scenario())


def test_real_clock_yields_even_when_late():
    """A loop that is behind still lets other tasks (its socket readers) run."""
    async def scenario():
        clock, ran = RealClock(), []

        async def other():
            ran.append(True)
        asyncio.create_task(other())
        await clock.sleep_until(clock.now_s() - 1.0)
        assert ran == [True]
    asyncio.run(scenario())


def test_real_clock_wait_for_keeps_a_wall_floor_when_sped_up():
    async def scenario():
        clock = RealClock(speedup=100.0)
        late = asyncio.create_task(asyncio.sleep(0.1, result="late answer"))
        # 1 s of clock time is 10 ms of wall time at 100x, but an answer's transport does not speed up:
        # the floor (WALL_TIMEOUT_FLOOR_S, 0.3 s) lets a 0.1 s answer arrive
        assert await clock.wait_for(late, 1.0) == "late answer"
    asyncio.run(scenario())


@pytest.mark.parametrize("make_clock", [RealClock, SimClock])
def test_a_cancellation_arriving_with_the_answer_is_not_lost(make_clock):
    # asyncio.wait_for in Python 3.11 returns the answer and drops such a cancellation: a cancelled control
    # loop then ran on forever and a landed flight never exited
    async def scenario():
        clock, event, cycles = make_clock(), asyncio.Event(), []

        async def loop():
            while True:
                await clock.wait_for(event.wait(), 10.0)
                cycles.append(1)
        task = asyncio.create_task(loop())
        for _ in range(3):
            await asyncio.sleep(0)
        event.set()
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await asyncio.wait_for(task, 1.0)
    asyncio.run(scenario())


def _slices(n, log):
    for i in range(n):
        log.append(("slice", i))
        yield
    return "done"


def test_real_clock_runs_a_sliced_computation_between_other_tasks():
    async def scenario():
        clock, log = RealClock(), []

        async def other():
            for _ in range(3):
                log.append(("other",))
                await asyncio.sleep(0)

        def slow_slices():  # each slice longer than the budget: the loop runs between every two
            for i in range(3):
                log.append(("slice", i))
                until = time.perf_counter() + 2 * SLICE_BUDGET_S
                while time.perf_counter() < until:
                    pass
                yield
            return "done"
        task = asyncio.create_task(other())
        result = await clock.run_steps(slow_slices())
        await task
        return result, log
    result, log = asyncio.run(scenario())
    assert result == "done"
    # the other task ran between the slices, not only after the last one
    assert [entry[0] for entry in log].count("slice") == 3
    assert log.index(("other",)) < log.index(("slice", 2))


def test_sim_clock_runs_a_sliced_computation_at_one_instant():
    async def scenario():
        clock, log = SimClock(start_s=4.0), []
        result = await clock.run_steps(_slices(50, log))
        return result, clock.now_s(), log
    result, now, log = asyncio.run(scenario())
    assert result == "done" and now == 4.0 and len(log) == 50

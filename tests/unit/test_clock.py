import asyncio

import pytest

from companion.clock import RealClock, SimClock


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

"""The nodes of companion/nodes/ and their composition (companion/app.py), each on its own."""

from __future__ import annotations

import asyncio

import pytest

from companion.app import guarded
from companion.clock import RealClock
from companion.flow.node import AttitudeHistory, FlowNode
from companion.mission.mission_file import load_mission
from companion.nodes.route import RouteNode
from profiles import load_profile

PROFILE = load_profile("sitl-quad")


def test_a_node_that_fails_ends_the_flight_instead_of_the_process():
    """A real flow node on a camera source that yields something that is not a frame (a driver's bug): the node
    raises what nothing in it expected; guarded says so once, and the rest of the TaskGroup runs on."""
    class BrokenCamera:
        async def frames(self):
            yield None

    async def run():
        failures, beats = [], []

        async def other_node():
            while True:
                beats.append(1)
                await asyncio.sleep(0.01)

        node = FlowNode(PROFILE, BrokenCamera(), AttitudeHistory(), lambda: 2.0, lambda sample, frame: None,
                        RealClock())
        async with asyncio.TaskGroup() as tg:
            other = tg.create_task(other_node())
            await asyncio.wait_for(guarded("flow", node.run(), failures.append), 5.0)
            await asyncio.sleep(0.05)
            assert not other.done()   # the TaskGroup was not torn down
            other.cancel()
        return failures, beats

    failures, beats = asyncio.run(run())
    assert len(failures) == 1 and failures[0].startswith("the flow node failed: "), failures
    assert len(beats) >= 3


def test_a_cancelled_node_is_cancelled_not_failed():
    async def run():
        failures = []
        task = asyncio.ensure_future(guarded("driver", asyncio.sleep(10.0), failures.append))
        await asyncio.sleep(0.01)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        return failures

    assert asyncio.run(run()) == []


def test_the_route_from_a_mission_item_and_what_is_left_of_it():
    mission = load_mission("square")
    route = RouteNode(PROFILE, RealClock())
    points, seqs, periodic = route.from_mission(mission, 2)
    assert points[0] == mission.waypoints_ned_m[2] and seqs[0] == 2
    route.set(points, seqs, periodic)
    assert len(route.plan) > 0
    here = (points[0][0] + 0.5, points[0][1], points[0][2])
    left, left_seqs, _ = route.remaining(here, 1)
    assert left[0] == here and left_seqs[0] is None and left[1:] == route.points[route.plan.at(1).source_index:]
    assert route.remaining(here, None) == ([], [], False)
    passed, current = route.reached(0, 1)
    assert passed == [seqs[0]] and current == route.seqs[route.plan.at(1).source_index]


def test_a_replan_waits_for_the_cycle_and_a_newer_route_drops_it():
    async def run():
        route = RouteNode(PROFILE, RealClock())
        mission = load_mission("square")
        route.set(*route.from_mission(mission, 0))
        route.speed_cap_m_s = 0.5
        route.start_replan()
        for _ in range(200):
            if route.replanned is not None:
                break
            await asyncio.sleep(0.005)
        plan = route.take_replanned()
        assert plan is route.plan and route.replanned is None
        assert max(w.turn_speed_m_s for w in plan.waypoints) <= 0.5 + 1e-9   # planned under the cap
        route.start_replan()
        route.set(*route.from_mission(mission, 1))   # a new route before the re-plan finished
        await asyncio.sleep(0.2)
        assert route.replanned is None
        return plan

    assert len(asyncio.run(run())) > 0


def test_merged_waypoints_are_said_in_the_flight_log_as_plan_says_them(caplog):
    # issue 13: `companion plan` said a merged duplicate waypoint, the flight's log did not
    route = RouteNode(PROFILE, RealClock())
    with caplog.at_level("WARNING", logger="companion.route"):
        route.set([(0.0, 0.0, -2.0), (5.0, 0.0, -2.0), (5.1, 0.0, -2.0), (5.0, 5.0, -2.0)], [0, 1, 2, 3], False)
    assert route.plan.removed_indices   # 0.1 m apart, R_conf 0.25 m
    said = [r.getMessage() for r in caplog.records]
    assert said == ["merged 1 waypoint closer than R_conf (0.25 m) to their neighbours: 2"], said

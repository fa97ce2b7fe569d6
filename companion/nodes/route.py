"""The route node: the route being flown and its plan (companion.planning.trajectory).

A route is a list of points, the mission item of each (None for a point that is not one) and whether
it loops. Its plan is computed in slices between control cycles (``Clock.run_steps``), so a long route
never stalls the loop; a re-plan with new settings (a parameter set, MAV_CMD_DO_CHANGE_SPEED) runs off
the loop too and waits in ``replanned`` until the control loop swaps it in at a cycle boundary. A
newer route or re-plan cancels one still running: a stale plan can never swap in.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging

from companion.planning.trajectory import PlannerConfig, merged_text, plan_trajectory, plan_trajectory_steps

log = logging.getLogger("companion.route")


class RouteNode:
    def __init__(self, profile, clock):
        self.profile, self.clock = profile, clock   # the profile in force (the control loop applies changes)
        self.points: list = []
        self.seqs: list = []
        self.periodic = False
        self.speed_cap_m_s: float | None = None     # MAV_CMD_DO_CHANGE_SPEED
        self.plan = plan_trajectory([], False, self.config())
        self.replanned = None                       # a re-plan ready to swap in at the next cycle
        self._replan_task: asyncio.Task | None = None

    def config(self) -> PlannerConfig:
        """The profile's planner settings, with v_at_max lowered to a MAV_CMD_DO_CHANGE_SPEED cap: the speed
        plan then brakes for turns and stops from the capped speed, rather than the controller clipping it."""
        config = PlannerConfig.from_profile(self.profile)
        cap = self.speed_cap_m_s
        if cap is not None and cap < config.v_at_max_m_s:
            config = dataclasses.replace(config, v_at_max_m_s=cap, v_stall_turn_m_s=min(config.v_stall_turn_m_s, cap))
        return config

    def set(self, points: list, seqs: list, periodic: bool, plan=None) -> None:
        """Fly ``points`` from now on, planned as ``plan`` (planned here if not given). Any re-plan of the
        previous route is dropped."""
        if plan is None:
            plan = plan_trajectory(list(points), periodic, self.config())
        self.points, self.seqs, self.periodic = list(points), list(seqs), periodic
        self.plan = plan
        self.cancel()
        if (merged := merged_text(plan, self.seqs)) is not None:   # as `companion plan` says it
            log.warning("%s", merged)

    async def plan_and_set(self, points: list, seqs: list, periodic: bool) -> None:
        """:meth:`set`, planned in slices between control cycles: the route and its plan change together once
        it is ready."""
        plan = await self.clock.run_steps(plan_trajectory_steps(list(points), periodic, self.config()))
        self.set(points, seqs, periodic, plan)

    def start_replan(self) -> None:
        """Re-plan the route being flown with the settings now in force, off the control loop; ``replanned``
        holds it when ready. A newer request replaces one still running."""
        self.cancel()
        points, periodic, config = list(self.points), self.periodic, self.config()

        async def replan() -> None:
            try:
                self.replanned = await self.clock.run_steps(plan_trajectory_steps(points, periodic, config))
            except (ValueError, ArithmeticError) as exc:  # not expected: the route was planned before
                log.error("re-planning failed (%s): flying on the route as planned before", exc)

        self._replan_task = asyncio.get_running_loop().create_task(replan())

    def take_replanned(self):
        """The re-plan ready to swap in (None: none); it becomes the plan."""
        plan, self.replanned, self._replan_task = self.replanned, None, None
        if plan is not None:
            self.plan = plan
        return plan

    def cancel(self) -> None:
        """Drop a re-plan still running or waiting (a cancelled one never sets ``replanned``)."""
        self.replanned = None
        if self._replan_task is not None:
            self._replan_task.cancel()
            self._replan_task = None

    @staticmethod
    def from_mission(mission, start_seq: int) -> tuple[list, list, bool]:
        """The mission's route from waypoint ``start_seq`` of its first lap: (points, seqs, periodic)."""
        from companion.mission.items import waypoint_seqs
        points, periodic = mission.route()
        seqs = waypoint_seqs(mission)
        start = min(max(start_seq, 0), len(mission.waypoints_ned_m) - 1)
        if periodic:  # an endless periodic route starting elsewhere is the same loop, rotated
            points, seqs = points[start:] + points[:start], seqs[start:] + seqs[:start]
        else:
            points, seqs = points[start:], seqs[start:]
        return points, seqs, periodic

    def remaining(self, here, next_k: int | None) -> tuple[list, list, bool]:
        """What is left of the route being flown from the estimate ``here``, the planner's next plan point being
        ``next_k`` (None: not on the route): to the next waypoint, and on."""
        if next_k is None or len(self.plan) == 0:
            return [], [], False
        nxt = self.plan.at(next_k).source_index
        if self.periodic:
            return self.points[nxt:] + self.points[:nxt], self.seqs[nxt:] + self.seqs[:nxt], True
        return [tuple(here)] + self.points[nxt:], [None] + self.seqs[nxt:], False

    def reached(self, before_k: int, after_k: int) -> tuple[list[int], int | None]:
        """The mission items passed between plan points ``before_k`` and ``after_k``, and the item now next
        (None: a point that is not one)."""
        if not len(self.plan):
            return [], None
        passed = [seq for k in range(before_k, after_k)
                  if (seq := self.seqs[self.plan.at(k).source_index]) is not None]
        return passed, self.seqs[self.plan.at(after_k).source_index]

"""An expert driver with privileged access to the simulator: gap acceptance, IDM, pure pursuit.

It is **not a learned policy**, and it is not limited to what a policy observes: it reads the
simulator's privileged state, the route and every lane of the map, every other vehicle
(:meth:`World.others`), every static object and the ego's exact pose. It proves that a scenario
can be driven and gives learned policies an upper reference. It drives within the ego's own
limits: the scenario's acceleration, braking and steering angle, and the top speed.

Each step, in highway-env's frame (y down, headings clockwise, lateral offsets > 0 right):

1. **Lane choice** among the ego's through lane and its neighbours (never a ramp lane, which
   ends; from a ramp lane it merges left): MOBIL's incentive, the IDM acceleration the ego would
   have in the lane against the current one (threshold and cooldown against dithering), and its
   safety criterion: room ahead and behind, and how hard the new follower would have to brake.
   No change starts in or just before a junction that cross traffic is in or due at.
2. **Corridor**: the chosen lane's centre line, reached along the path the steering takes there
   (its linearised closed loop, see :func:`pursuit_offset`). A box that overlaps the corridor ahead
   is a leader.
3. **Speed**: IDM behind the nearest leader, behind the first point where a constant-velocity
   prediction of another vehicle meets the ego on its corridor (crossing or cutting-in traffic)
   and before the entry of a junction that cross traffic is in or due at (so that the ego need
   not stop inside one), with a desired speed capped by the curvature ahead.
4. **Steering**: pure pursuit of the rear axle on the chosen lane, in the lane's frame and on top
   of the lane's own curvature (so that it cuts no corner), through highway-env's kinematic
   bicycle.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, replace

import numpy as np

from arl_planner.contract.config import Config, field
from arl_sim_bridge.expert_view import (
    BEHIND,
    FREE_GAP,
    Body,
    Boxes,
    Gaps,
    Junctions,
    LaneView,
    meets,
)
from arl_sim_bridge.world import EgoVehicle, World


@dataclass(frozen=True)
class Idm(Config):
    """Intelligent Driver Model parameters of the ego (gaps bumper to bumper)."""

    time_headway: float = field(default=1.0, gt=0.0, doc="desired time gap [s]")
    jam_gap: float = field(default=9.0, gt=0.0,
                           doc="gap at a standstill; room to steer round a stopped car [m]")
    comfort_braking: float = field(default=3.0, gt=0.0, doc="comfortable deceleration [m/s^2]")
    delta: float = field(default=4.0, gt=0.0, doc="acceleration exponent")

    def acceleration(self, speed: float, desired: float, max_acceleration: float,
                     gap: np.ndarray, leader_speed: np.ndarray) -> np.ndarray:
        """IDM acceleration behind each leader (``gap`` inf: none)."""
        wanted = self.jam_gap + np.maximum(
            0.0, speed * self.time_headway + speed * (speed - leader_speed)
            / (2 * np.sqrt(max_acceleration * self.comfort_braking)))
        interaction = (wanted / np.maximum(gap, 0.1)) ** 2
        return max_acceleration * (1.0 - (speed / desired) ** self.delta - interaction)


def pursuit_offset(d: np.ndarray, offset: float, heading_error: float,
                   lookahead: float) -> np.ndarray:
    """Lateral offset from a lane centre after ``d`` metres of :meth:`LaneView.pursuit`.

    Linearised, its lateral error obeys ``e'' = -2 e / L^2 - 2 e' / L`` along the lane
    (lookahead ``L``), so ``e(d) = exp(-x) (e0 cos x + (e0 + L psi0) sin x)`` with ``x = d / L``.
    """
    x = np.maximum(d, 0.0) / lookahead
    return np.exp(-x) * (offset * np.cos(x) + (offset + lookahead * heading_error) * np.sin(x))


def steering_for_curvature(curvature: float, length: float, max_steering: float) -> float:
    """Command in [-1, 1] that drives the rear axle on a path of ``curvature``.

    highway-env's ``Vehicle.step`` moves the centre at the slip angle
    ``beta = arctan(tan(delta) / 2)`` to the heading and turns at ``v sin(beta) / (LENGTH / 2)``:
    a bicycle whose rear axle, ``LENGTH / 2`` behind the centre, moves along the heading on a
    path of curvature ``tan(delta) / LENGTH``. Signs are highway-env's (> 0 turns clockwise).
    """
    return float(np.clip(np.arctan(curvature * length) / max_steering, -1.0, 1.0))


@dataclass
class ExpertDriver(Config):
    """Privileged rule-based driver (not learned): ``act(world)`` gives ``[steering, throttle]``.

    Its parameters are validated on construction (:class:`Config`); each field's ``doc``
    says what it does."""

    idm: Idm = field(default_factory=Idm, doc="the ego's car-following model")
    lateral_acceleration: float = field(default=3.0, gt=0.0,
                                        doc="comfortable lateral acceleration in bends [m/s^2]")
    lookahead_time: float = field(default=0.8, gt=0.0,
                                  doc="pure pursuit lookahead per m/s of speed [s]")
    min_lookahead: float = field(
        default=6.0, gt=0.0,
        doc="shortest lookahead; long enough that a one-lane change stays within the steering "
            "limit [m]")
    change_threshold: float = field(
        default=0.3, gt=0.0,
        doc="acceleration gain a lane change must bring (MOBIL's threshold) [m/s^2]")
    cooldown: float = field(default=3.0, gt=0.0,
                            doc="time after deciding a lane change before the next decision [s]")
    junction_clearance: float = field(
        default=3.0, gt=0.0,
        doc="no lane change starts inside a junction, or this many lookaheads before one, "
            "while cross traffic is in it or predicted there (the lanes there cross its "
            "paths). The ego also waits at a junction's entry while it is so busy, so that it "
            "need not stop inside.")
    safe_braking: float = field(
        default=2.0, gt=0.0,
        doc="the most a new follower, or the ego behind its new leader, may have to brake for "
            "a lane change to start [m/s^2]; twice that aborts one under way")
    safe_gap: float = field(default=2.0, gt=0.0,
                            doc="least bumper gap ahead and behind in the target lane [m]")
    reaction_time: float = field(
        default=0.5, gt=0.0,
        doc="a new follower's reaction time (adds its speed times this to its gap) [s]")
    margin: float = field(
        default=0.3, gt=0.0,
        doc="lateral clearance kept to other boxes when moving; it shrinks to a quarter at a "
            "standstill, so that the ego can creep round a box it stopped close to [m]")
    horizon: float = field(default=3.0, gt=0.0,
                           doc="how far ahead in time other vehicles are predicted [s]")
    creep_speed: float = field(
        default=2.0, gt=0.0,
        doc="least ego speed assumed in the prediction, so a stopped ego waits for a crossing "
            "vehicle instead of starting into it [m/s]")
    _world: World | None = dataclasses.field(default=None, init=False, repr=False)
    _target: int = dataclasses.field(default=0, init=False, repr=False)
    _decided: int = dataclasses.field(default=-(10 ** 9), init=False, repr=False)
    _junctions: Junctions | None = dataclasses.field(default=None, init=False, repr=False)

    def act(self, world: World) -> np.ndarray:
        """Return ``[steering, throttle]`` in [-1, 1] (REP 103: positive steers left)."""
        if not isinstance(world, World):
            raise TypeError(f"the expert drives a World, got {type(world).__name__}")
        ego, local, limits, road = world.ego, world.local, world.scenario.ego, world.road
        if world is not self._world:  # a new episode
            self._world, self._target, self._decided = world, local.lane, -(10 ** 9)
            self._junctions = Junctions.of(road)
        assert self._junctions is not None  # set with self._world
        speed = ego.speed
        body = Body(ego.LENGTH / 2, ego.WIDTH / 2, self.margin * min(1.0, (1.0 + speed) / 4.0))
        lookahead = max(self.min_lookahead, self.lookahead_time * speed)
        ahead = 30.0 + speed * self.horizon + speed ** 2 / (2 * self.idm.comfort_braking)
        times = np.arange(1, int(self.horizon / world.dt) + 1) * world.dt
        boxes = Boxes.near(world, ahead + BEHIND, times)

        current = min(local.lane, road.lane_count)
        views = {lane: LaneView.of(world, lane, ahead, boxes)
                 for lane in (current - 1, current, current + 1)
                 if 0 <= lane < road.lane_count or lane == current}
        gaps = {lane: Gaps.of(view, view.blocking(np.zeros(len(view.d)), body), body)
                for lane, view in views.items()}
        if current == road.lane_count:  # a ramp lane ends: its end is a standing car
            end = road.lanes.length[local.lane_id] - local.s - body.half_length
            gaps[current] = replace(gaps[current], ahead=min(gaps[current].ahead, end),
                                    ahead_speed=0.0)
        desired = self._desired_speed(world, views[current])
        lane = min(current, road.lane_count - 1)
        busy = self._junctions.busy(boxes)
        # No lane change into the paths of cross traffic: not in or just before a busy junction.
        self._choose(world, current, gaps, speed, desired,
                     (busy & self._junctions.within(lane, local.route_s,
                                                    self.junction_clearance * lookahead)).any())
        target = views[self._target]

        # The centre leads the rear axle's path by the distance between them (to first order).
        offset = pursuit_offset(target.d - target.rear, target.offset, target.heading_error,
                                lookahead)
        corridor = Gaps.of(target, target.blocking(offset, body), body)
        leaders = [(corridor.ahead, corridor.ahead_speed),
                   (self._conflict(ego, target, offset, boxes, times, body), 0.0)]
        if self._target == road.lane_count:
            leaders.append((gaps[self._target].ahead, 0.0))
        # It waits (a standing car beyond the entry holds its front a metre before it) while it
        # can still stop there, braking as hard as it can.
        entry = self._junctions.wait_at(lane, local.route_s + body.half_length,
                                        speed ** 2 / (2 * limits.max_braking), busy)
        leaders.append((entry - 1.0 + self.idm.jam_gap, 0.0))
        gap, leader_speed = np.array(leaders).T
        accel = float(np.clip(self.idm.acceleration(speed, desired, limits.max_acceleration,
                                                    gap, leader_speed).min(),
                              -limits.max_braking, limits.max_acceleration))
        throttle = accel / (limits.max_acceleration if accel > 0 else limits.max_braking)

        steering = steering_for_curvature(target.pursuit(lookahead, speed * world.dt),
                                          ego.LENGTH, np.deg2rad(limits.max_steering_deg))
        return np.clip(np.array([-steering, throttle]), -1.0, 1.0)  # REP 103 steers left

    def adopt_lane(self, world: World) -> None:
        """Take the lane the ego is in as the chosen one, for a labeller whose student drove the
        car into it: the expert would steer back to the lane it had chosen, a choice no
        observation shows, and the student would learn contradicting labels."""
        if world is self._world:
            self._target = min(world.local.lane, world.road.lane_count)

    def _choose(self, world: World, current: int, gaps: dict[int, Gaps], speed: float,
                desired: float, hold: bool) -> None:
        """Update the target lane: MOBIL's incentive and safety criterion, with hysteresis;
        ``hold`` forbids starting a change."""
        max_acceleration = world.scenario.ego.max_acceleration
        if self._target not in gaps:
            self._target = current

        def accel(lane: int) -> float:
            g = gaps[lane]
            return float(self.idm.acceleration(speed, desired, max_acceleration,
                                               np.array([g.ahead]), np.array([g.ahead_speed]))[0])

        def safe(lane: int, braking: float) -> bool:
            g = gaps[lane]
            closing = max(g.behind_speed - speed, 0.0)
            room = g.behind - self.safe_gap - g.behind_speed * self.reaction_time
            return (g.ahead > self.safe_gap and accel(lane) > -braking and room > 0
                    and closing ** 2 < 2 * braking * room)

        if self._target != current:
            if not safe(self._target, 2 * self.safe_braking):
                self._target = current  # abort: back to the lane the ego is mostly in
        elif not hold and world.steps - self._decided >= self.cooldown / world.dt:
            ramp = current == world.road.lane_count
            best = max((lane for lane in gaps if lane != current), key=accel, default=current)
            if best != current and (ramp or accel(best) > accel(current) + self.change_threshold) \
                    and safe(best, self.safe_braking):
                self._target, self._decided = best, world.steps

    def _desired_speed(self, world: World, view: LaneView) -> float:
        """Top speed, capped so that the ego can brake comfortably to each bend's speed."""
        ahead = view.d >= 0
        bend = np.sqrt(self.lateral_acceleration
                       / np.maximum(np.abs(view.curvature[ahead]), 1e-6))
        reach = np.sqrt(bend ** 2 + 2 * self.idm.comfort_braking * view.d[ahead])
        return float(max(min(world.max_speed, reach.min()), 0.5))

    def _conflict(self, ego: EgoVehicle, view: LaneView, offset: np.ndarray, boxes: Boxes,
                  times: np.ndarray, body: Body) -> float:
        """Distance along the corridor to the first predicted meeting with a moving vehicle that
        is neither a leader in it nor following the ego, and that waiting avoids (inf: none).

        A vehicle predicted to run into the ego even where it stands now is no reason to stop
        (inside a junction, stopping would leave the ego in its way): the ego drives on.
        """
        travel = max(ego.speed, self.creep_speed) * times                       # (T,)
        normal = np.column_stack([-np.sin(view.heading), np.cos(view.heading)])
        path = view.xy + offset[:, None] * normal
        moving = meets(np.column_stack([np.interp(travel, view.d, path[:, 0]),
                                         np.interp(travel, view.d, path[:, 1])]),
                        np.interp(travel, view.d, view.heading), boxes, body)
        standing = meets(np.broadcast_to(ego.position, (len(times), 2)),
                          np.full(len(times), ego.heading), boxes, body)
        following = (view.along <= 0) & (np.cos(boxes.heading - np.interp(
            view.along, view.d, view.heading)) > 0.7)
        ignored = following | view.blocking(offset, body) | (boxes.speed < 0.1) \
            | standing.any(axis=0)
        first = np.flatnonzero((moving & ~ignored[None, :]).any(axis=1))
        return float(travel[first[0]]) if len(first) else FREE_GAP

"""The world and its fixed step: ``step(world, commands, dt_s) -> world``.

The step is pure physics: it reads a world snapshot and the commands and
returns the next snapshot. It draws no random numbers; drivers and
controllers, which do, get the injected ``numpy.random.Generator`` one level
up (``tgld.episode``). Given the same inputs it returns the same world.

Order within a step, as in HighwayEnv: commands are decided first on the old
snapshot, then every vehicle is integrated with them, then collisions are
detected on the new snapshot.

A crash is a crash (issue 14; the paper is silent, these are our choices):
vehicles that touch become wrecks (``World.wrecked``). Each touching pair is
put back in contact (the contact resolution below: nobody drives through
anybody), both take their common speed (a perfectly inelastic impact of equal
masses), and from then on a wreck ignores its commands and slides to rest at
``WRECK_DECEL_MPS2``. Wrecks in contact slide alike, so they stop in contact.
A vehicle at the hard ramp end stops there.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from tgld.idm import IdmParams, idm_accel_mps2
from tgld.road import RAMP_LANE, Road
from tgld.vehicle import (
    ROLE_HV,
    ROLE_SV,
    Command,
    LateralPlan,
    Vehicle,
    VehicleLimits,
    plan_eval,
    quintic_plan,
)

RAMP_END_ID = "RAMP_END"
"""Name of the hard end of the acceleration lane in collision records."""

_NO_COMMAND = Command()


STOP_JERK_SHARE = 0.8
"""A comfort-limited vehicle comes to rest with a jerk of this share of its comfort jerk [-]
(2 m/s^3 for the AVs' 2.5): below the comfort limiter, and the last step's jump stays under 5 m/s^3."""


WRECK_DECEL_MPS2 = 7.0
"""Deceleration of a wreck sliding to rest [m/s^2]: a locked-wheel stop on dry asphalt, friction about 0.7
(our choice; the paper is silent on what happens after a collision)."""
CONTACT_TOLERANCE_M = 0.01
"""Largest overlap of two vehicles that the contact resolution leaves [m]: rounding only."""


@dataclass(frozen=True, slots=True)
class SimParams:
    """Parameters of the physics step."""

    road: Road = field(default_factory=Road)
    """Road geometry."""
    av_limits: VehicleLimits = field(default_factory=VehicleLimits)
    """Limits of every automated vehicle (SV, AV, LV)."""
    hv_limits: VehicleLimits = field(
        default_factory=lambda: VehicleLimits(max_accel_mps2=3.5, max_decel_mps2=9.0, max_jerk_mps3=30.0)
    )
    """Limits of the human-driven vehicle: a person may brake and jerk harder."""
    av_idm: IdmParams = field(default_factory=IdmParams)
    """IDM of the AVs when no controller commands them."""

    def limits(self, role: str) -> VehicleLimits:
        """The limits that apply to a vehicle of ``role``."""
        return self.hv_limits if role == ROLE_HV else self.av_limits


@dataclass(frozen=True, slots=True)
class World:
    """One snapshot of the simulation."""

    t_s: float
    """Sim time [s]."""
    tick: int
    """Number of steps taken."""
    vehicles: tuple[Vehicle, ...]
    """All vehicles, in a fixed order."""
    params: SimParams
    """Parameters the step uses."""
    collisions: tuple[tuple[float, str, str], ...] = ()
    """Every collision so far as (t_s, vid_a, vid_b); vid_b may be ``RAMP_END_ID``."""
    wrecked: frozenset[str] = frozenset()
    """Ids of the vehicles that have collided: they ignore commands and slide to rest."""

    def vehicle(self, vid: str) -> Vehicle:
        """The vehicle with id ``vid``; KeyError if there is none."""
        for v in self.vehicles:
            if v.vid == vid:
                return v
        raise KeyError(vid)

    def index(self, vid: str) -> int:
        """Position of ``vid`` in ``vehicles``."""
        for i, v in enumerate(self.vehicles):
            if v.vid == vid:
                return i
        raise KeyError(vid)

    @property
    def collided(self) -> bool:
        """True once any collision has happened."""
        return bool(self.collisions)


def occupies(v: Vehicle, lane: int) -> bool:
    """Whether ``v`` is in ``lane``: its own lane, or either lane of an active change."""
    if v.plan is not None:
        return lane == v.plan.from_lane or lane == v.plan.to_lane
    return v.lane == lane


def share_lane(a: Vehicle, b: Vehicle) -> bool:
    """Whether ``a`` and ``b`` occupy a common lane (either lane of a change counts)."""
    lanes_a = (a.plan.from_lane, a.plan.to_lane) if a.plan is not None else (a.lane,)
    return any(occupies(b, lane) for lane in lanes_a)


def leader_in_lane(vehicles: tuple[Vehicle, ...], ego: Vehicle, lane: int) -> Vehicle | None:
    """Nearest vehicle ahead of ``ego`` (by centre) that occupies ``lane``."""
    best: Vehicle | None = None
    best_x = math.inf
    ex = ego.x_m
    for v in vehicles:
        vx = v.x_m
        if ex < vx < best_x and v is not ego:
            p = v.plan  # inlined ``occupies``: this runs for every vehicle pair every tick
            if (v.lane == lane) if p is None else (lane == p.from_lane or lane == p.to_lane):
                best, best_x = v, vx
    return best


def follower_in_lane(vehicles: tuple[Vehicle, ...], ego: Vehicle, lane: int) -> Vehicle | None:
    """Nearest vehicle behind ``ego`` (by centre, ties count as behind) that occupies ``lane``."""
    best: Vehicle | None = None
    best_x = -math.inf
    ex = ego.x_m
    for v in vehicles:
        vx = v.x_m
        if best_x < vx <= ex and v is not ego:
            p = v.plan
            if (v.lane == lane) if p is None else (lane == p.from_lane or lane == p.to_lane):
                best, best_x = v, vx
    return best


def bumper_gap_m(rear: Vehicle, front: Vehicle) -> float:
    """Longitudinal gap from the front bumper of ``rear`` to the rear bumper of ``front`` [m]."""
    return (front.x_m - 0.5 * front.length_m) - (rear.x_m + 0.5 * rear.length_m)


def idm_for(world_vehicles: tuple[Vehicle, ...], ego: Vehicle, idm: IdmParams, road: Road) -> float:
    """IDM acceleration of ``ego`` [m/s^2] against every lane it occupies.

    A vehicle in the acceleration lane also treats the hard ramp end as a
    stopped obstacle, so IDM alone never drives into it.
    """
    lanes = (ego.plan.from_lane, ego.plan.to_lane) if ego.plan is not None else (ego.lane,)
    acc = math.inf
    for lane in lanes:
        lead = leader_in_lane(world_vehicles, ego, lane)
        if lead is None:
            a = idm_accel_mps2(idm, ego.speed_mps, None, 0.0)
        else:
            a = idm_accel_mps2(idm, ego.speed_mps, bumper_gap_m(ego, lead), lead.speed_mps, lead.accel_mps2)
        acc = min(acc, a)
    if ego.lane == RAMP_LANE and ego.target_lane == RAMP_LANE:
        gap = road.ramp_end_m - ego.front_x_m
        acc = min(acc, idm_accel_mps2(idm, ego.speed_mps, gap, 0.0))
    return acc


def _integrate(
    v: Vehicle, cmd: Command, accel_target: float, lim: VehicleLimits, road: Road, t_s: float, dt_s: float
) -> Vehicle:
    # Longitudinal: jerk limit, then acceleration limits, then speed in [0, max]. An automated
    # vehicle tracks its commands within a comfort jerk limit (ISO 15622 bounds an ACC's jerk to
    # 2.5 m/s^3), except for hard braking (a request of emergency_decel_mps2 or more), which gets
    # the actuator's full jerk: comfort never delays an emergency stop.
    a_prev = v.accel_mps2
    jerk_lim = lim.max_jerk_mps3
    if lim.comfort_jerk_mps3 is not None and accel_target > -lim.emergency_decel_mps2:
        jerk_lim = lim.comfort_jerk_mps3
    da_max = jerk_lim * dt_s
    a = min(max(accel_target, a_prev - da_max), a_prev + da_max)
    a = min(max(a, -lim.max_decel_mps2), lim.max_accel_mps2)
    if lim.comfort_jerk_mps3 is not None and accel_target > -lim.emergency_decel_mps2 and a < 0.0:
        # Jerk-limited stop (our choice; the paper is silent): a vehicle with a comfort jerk
        # releases its brake as it comes to rest, |a| <= sqrt(2 j v) with j = STOP_JERK_SHARE of
        # the comfort jerk, so the deceleration reaches 0 with the speed instead of dropping to 0
        # in one step (which read 90 m/s^3). The last step's jump is then at most 2 j dt / dt = 2 j.
        # The release itself stays within the comfort jerk (a state braking harder than the
        # rule allows, after an emergency request, releases at that jerk).
        release = -math.sqrt(2.0 * STOP_JERK_SHARE * lim.comfort_jerk_mps3 * max(v.speed_mps, 0.0))
        a = max(a, min(release, a_prev + lim.comfort_jerk_mps3 * dt_s))
    speed = v.speed_mps + a * dt_s
    if speed < 0.0:
        # Stops within the step: the true mean acceleration is what brings it to rest.
        a = -v.speed_mps / dt_s
        speed = 0.0
    elif speed > lim.max_speed_mps:
        a = (lim.max_speed_mps - v.speed_mps) / dt_s
        speed = lim.max_speed_mps
    x = v.x_m + 0.5 * (v.speed_mps + speed) * dt_s
    jerk = (a - a_prev) / dt_s

    # Lateral: start, abort or follow a quintic path.
    plan = v.plan
    t_next = t_s + dt_s
    if plan is None and cmd.lane_change_to is not None and cmd.lane_change_to != v.lane:
        if road.can_change_lane(v.x_m, v.lane, cmd.lane_change_to):
            duration = cmd.lane_change_duration_s or lim.lane_change_duration_s
            plan = quintic_plan(
                t_s, duration, v.y_m, 0.0, 0.0, road.lane_center_y_m(cmd.lane_change_to), v.lane, cmd.lane_change_to
            )
    elif plan is not None and cmd.abort_lane_change and not plan.aborted:
        y0, vy0, ay0, _ = plan_eval(plan, t_s)
        # The way back takes the remaining share of the manoeuvre, at least half of it.
        done = min(max((t_s - plan.t0_s) / plan.duration_s, 0.0), 1.0)
        back_s = max(0.5, done) * plan.duration_s
        plan = quintic_plan(
            t_s, back_s, y0, vy0, ay0, road.lane_center_y_m(plan.from_lane), plan.to_lane, plan.from_lane, True
        )
    if plan is not None:
        y, vy, _, _ = plan_eval(plan, t_next)
        heading = math.atan2(vy, speed) if speed > 0.1 else 0.0
        if t_next - plan.t0_s >= plan.duration_s - 1e-9:
            lane = plan.to_lane
            plan = None
            heading = 0.0
            y = road.lane_center_y_m(lane)
            target = lane
        else:
            lane = road.lane_of_y(y)
            target = plan.to_lane
    else:
        y, heading, lane, target = v.y_m, 0.0, v.lane, v.lane
    blinker = v.blinker if cmd.blinker is None else cmd.blinker
    return Vehicle(v.vid, v.role, x, y, speed, a, jerk, heading, lane, target, blinker, v.length_m, v.width_m, plan)


def _corners(v: Vehicle) -> tuple[tuple[float, float], ...]:
    c, s = math.cos(v.heading_rad), math.sin(v.heading_rad)
    hl, hw = 0.5 * v.length_m, 0.5 * v.width_m
    return tuple(
        (v.x_m + dx * c - dy * s, v.y_m + dx * s + dy * c) for dx, dy in ((hl, hw), (hl, -hw), (-hl, -hw), (-hl, hw))
    )


def rectangles_overlap(a: Vehicle, b: Vehicle) -> bool:
    """Separating-axis test of the two vehicles' oriented body rectangles."""
    # Cheap reject: the bounding circles do not touch.
    ra = 0.5 * math.hypot(a.length_m, a.width_m)
    rb = 0.5 * math.hypot(b.length_m, b.width_m)
    dx, dy = a.x_m - b.x_m, a.y_m - b.y_m
    if dx * dx + dy * dy > (ra + rb) ** 2:
        return False
    ca, cb = _corners(a), _corners(b)
    for h in (a.heading_rad, b.heading_rad):
        for ax, ay in ((math.cos(h), math.sin(h)), (-math.sin(h), math.cos(h))):
            pa = [px * ax + py * ay for px, py in ca]
            pb = [px * ax + py * ay for px, py in cb]
            if max(pa) < min(pb) or max(pb) < min(pa):
                return False
    return True


def hits_ramp_end(v: Vehicle, road: Road) -> bool:
    """Whether ``v``'s front has reached the hard end while any of it is still in the ramp lane."""
    if v.front_x_m < road.ramp_end_m:
        return False
    right_edge = v.y_m - 0.5 * (abs(math.cos(v.heading_rad)) * v.width_m + abs(math.sin(v.heading_rad)) * v.length_m)
    return right_edge < 0.5 * road.lane_width_m


def detect_collisions(vehicles: tuple[Vehicle, ...], road: Road) -> list[tuple[str, str]]:
    """Every overlapping pair of vehicles, and every vehicle at the ramp end."""
    hits: list[tuple[str, str]] = []
    n = len(vehicles)
    for i in range(n):
        a = vehicles[i]
        ax, ay, ra = a.x_m, a.y_m, a.length_m + a.width_m
        for j in range(i + 1, n):
            b = vehicles[j]
            # Cheap reject: a half-diagonal is at most (L + W) / 2, so farther centres cannot touch.
            lim = 0.5 * (ra + b.length_m + b.width_m)
            dx = ax - b.x_m
            if -lim < dx < lim:
                dy = ay - b.y_m
                if -lim < dy < lim and rectangles_overlap(a, b):
                    hits.append((a.vid, b.vid))
        if (a.role == ROLE_SV or a.lane == RAMP_LANE) and ax + 0.5 * a.length_m >= road.ramp_end_m:
            if hits_ramp_end(a, road):
                hits.append((a.vid, RAMP_END_ID))
    return hits


def _wreck_slide(v: Vehicle, dt_s: float) -> Vehicle:
    """A wreck's step: no commands, no lane change, braking at ``WRECK_DECEL_MPS2`` to rest."""
    speed = max(0.0, v.speed_mps - WRECK_DECEL_MPS2 * dt_s)
    a = (speed - v.speed_mps) / dt_s
    x = v.x_m + 0.5 * (v.speed_mps + speed) * dt_s
    return v._replace(x_m=x, speed_mps=speed, accel_mps2=a, jerk_mps3=(a - v.accel_mps2) / dt_s, plan=None)


def _half_extent_x_m(v: Vehicle) -> float:
    return 0.5 * (abs(math.cos(v.heading_rad)) * v.length_m + abs(math.sin(v.heading_rad)) * v.width_m)


def _half_extent_y_m(v: Vehicle) -> float:
    return 0.5 * (abs(math.sin(v.heading_rad)) * v.length_m + abs(math.cos(v.heading_rad)) * v.width_m)


def _as_wreck(v: Vehicle, speed_mps: float, road: Road, **moved: float) -> Vehicle:
    """``v`` after an impact: its new speed, no lane change, its lane where its centre now is.

    The acceleration and jerk records keep the sliding deceleration, not the impulse of the impact
    (one step's speed jump is not a driving acceleration; the collision event marks the impact).
    """
    y = moved.get("y_m", v.y_m)
    lane = road.lane_of_y(y) if v.plan is not None or "y_m" in moved else v.lane
    return v._replace(
        x_m=moved.get("x_m", v.x_m),
        y_m=y,
        speed_mps=speed_mps,
        accel_mps2=-WRECK_DECEL_MPS2 if speed_mps > 0.0 else 0.0,
        jerk_mps3=0.0,
        lane=lane,
        target_lane=lane,
        plan=None,
    )


def resolve_contacts(vehicles: list[Vehicle], hits: list[tuple[str, str]], road: Road) -> set[str]:
    """Put every touching pair of ``hits`` back in contact, in place; the ids of the vehicles hit.

    A pair is separated along the axis it overlaps least (an axis-aligned
    estimate of the bodies): along the road the rear vehicle moves back to
    bumper contact (a rear-end impact), across it the vehicle changing lanes
    (else the second) moves back sideways (a side swipe). Both take their mean
    speed (equal masses, perfectly inelastic). A vehicle at the ramp end is
    put with its front at the end and stops. Chains (a car pushed back into
    the one behind it) are resolved by passes from the front, at most one per
    vehicle.
    """
    index = {v.vid: i for i, v in enumerate(vehicles)}
    wrecked: set[str] = set()
    pending = list(hits)
    for _ in range(len(vehicles) + 1):
        if not pending:
            break
        # From the front of the road backwards, so a push propagates to the vehicles behind.
        pending.sort(key=lambda h: -vehicles[index[h[0]]].x_m)
        for a_id, b_id in pending:
            a = vehicles[index[a_id]]
            if b_id == RAMP_END_ID:
                vehicles[index[a_id]] = _as_wreck(a, 0.0, road, x_m=min(a.x_m, road.ramp_end_m - _half_extent_x_m(a)))
                wrecked.add(a_id)
                continue
            b = vehicles[index[b_id]]
            rear, front = (a, b) if a.x_m <= b.x_m else (b, a)
            pen_x = rear.x_m + _half_extent_x_m(rear) - (front.x_m - _half_extent_x_m(front))
            dy = a.y_m - b.y_m
            pen_y = _half_extent_y_m(a) + _half_extent_y_m(b) - abs(dy)
            speed = 0.5 * (a.speed_mps + b.speed_mps)
            if pen_x <= pen_y:
                new_rear = _as_wreck(rear, speed, road, x_m=rear.x_m - max(pen_x, 0.0))
                new_front = _as_wreck(front, speed, road)
            else:
                side, other = (a, b) if a.plan is not None or b.plan is None else (b, a)
                away = 1.0 if side.y_m >= other.y_m else -1.0
                new_side = _as_wreck(side, speed, road, y_m=side.y_m + away * max(pen_y, 0.0))
                new_other = _as_wreck(other, speed, road)
                new_rear, new_front = (new_side, new_other) if side is rear else (new_other, new_side)
            vehicles[index[rear.vid]] = new_rear
            vehicles[index[front.vid]] = new_front
            wrecked.update((a_id, b_id))
        # A push may have closed on the vehicle behind: look again (new contacts only count once).
        pending = [h for h in detect_collisions(tuple(vehicles), road) if _overlap_m(vehicles, index, h, road) > 0.0]
    return wrecked


def _overlap_m(vehicles: list[Vehicle], index: dict[str, int], hit: tuple[str, str], road: Road) -> float:
    """How deep the pair of ``hit`` still overlaps [m] (the lesser axis); 0 when within the contact tolerance."""
    a = vehicles[index[hit[0]]]
    if hit[1] == RAMP_END_ID:
        depth = a.x_m + _half_extent_x_m(a) - road.ramp_end_m
    else:
        b = vehicles[index[hit[1]]]
        rear, front = (a, b) if a.x_m <= b.x_m else (b, a)
        pen_x = rear.x_m + _half_extent_x_m(rear) - (front.x_m - _half_extent_x_m(front))
        pen_y = _half_extent_y_m(a) + _half_extent_y_m(b) - abs(a.y_m - b.y_m)
        depth = min(pen_x, pen_y)
    return depth if depth > CONTACT_TOLERANCE_M else 0.0


def step(world: World, commands: Mapping[str, Command], dt_s: float) -> World:
    """Advance ``world`` by ``dt_s`` seconds under ``commands`` (keyed by vehicle id).

    A vehicle without an acceleration command follows IDM (``params.av_idm``);
    a wreck ignores its command and slides to rest. Touching vehicles are put
    back in contact (``resolve_contacts``). Returns the new world; the input
    is not modified.
    """
    p = world.params
    road = p.road
    vehicles = world.vehicles
    wrecked = world.wrecked
    av_lim, hv_lim, t_s = p.av_limits, p.hv_limits, world.t_s
    new: list[Vehicle] = []
    for v in vehicles:
        if wrecked and v.vid in wrecked:
            new.append(_wreck_slide(v, dt_s))
            continue
        cmd = commands.get(v.vid, _NO_COMMAND)
        target = cmd.accel_mps2
        if target is None:
            target = idm_for(vehicles, v, p.av_idm, road)
        new.append(_integrate(v, cmd, target, hv_lim if v.role == ROLE_HV else av_lim, road, t_s, dt_s))
    t_next = world.t_s + dt_s
    collisions = world.collisions
    hits = detect_collisions(tuple(new), road)
    if hits:
        known = {(a, b) for _, a, b in collisions}
        fresh = tuple((t_next, a, b) for a, b in hits if (a, b) not in known)
        collisions = collisions + fresh
        index = {v.vid: i for i, v in enumerate(new)}
        # A new contact makes wrecks; a known one is resolved again only if it overlaps past the tolerance.
        touching = [h for h in hits if h not in known or _overlap_m(new, index, h, road) > 0.0]
        if touching:
            wrecked = wrecked | resolve_contacts(new, touching, road)
    return World(t_next, world.tick + 1, tuple(new), p, collisions, wrecked)


def with_vehicle(world: World, vehicle: Vehicle) -> World:
    """``world`` with the vehicle of the same id replaced by ``vehicle``."""
    vs = tuple(vehicle if v.vid == vehicle.vid else v for v in world.vehicles)
    return World(world.t_s, world.tick, vs, world.params, world.collisions, world.wrecked)


__all__ = [
    "CONTACT_TOLERANCE_M",
    "RAMP_END_ID",
    "WRECK_DECEL_MPS2",
    "LateralPlan",
    "SimParams",
    "World",
    "bumper_gap_m",
    "detect_collisions",
    "follower_in_lane",
    "idm_for",
    "leader_in_lane",
    "occupies",
    "rectangles_overlap",
    "resolve_contacts",
    "share_lane",
    "step",
    "with_vehicle",
]

"""The simulation: one simulated multicopter in its world, with PX4's autopilot logic, its
camera and the one simulated clock — and no MAVLink.

What it owns, each piece of state in one place:

- ``params`` (:class:`~sim_bridge.autopilot.params.ParamStore`): the PX4 and ``KS_*``
  parameters; :meth:`Simulation.set_param` applies a change;
- ``vehicle`` (:class:`~sim_bridge.vehicle.Vehicle`: JSBSim F450, controller, land detector):
  the physical state, and whether the motors are armed or cut for good (crashed);
- ``missions`` (:class:`~sim_bridge.autopilot.mission_store.MissionStore`): the uploaded
  mission, geofence and rally lists;
- ``commander`` (:class:`~sim_bridge.autopilot.commander.Commander`): modes, PX4's rules and
  failsafes, with the mission's navigator; it reads armed/crashed from the vehicle and arms, disarms and terminates through
  it (nothing is copied between the two);
- ``world`` (:class:`~sim_bridge.world.World`): obstacles and the walking person;
- ``camera`` (:class:`~sim_bridge.camera.Camera`): depth and RGB at the vehicle's pose;
- ``battery`` (:class:`~sim_bridge.battery.Battery`);
- the clock :attr:`Simulation.time_s`: simulated seconds since the simulation was made,
  advanced only by control updates, never reset (a reset takes no time) — every timestamp the
  MAVLink adapter sends comes from it;
- the episode index and the last collision (:attr:`Simulation.collision_id`).

Units SI; positions and velocities NED (m, m/s; ground z = 0, up negative), body rates FRD
(rad/s), angles rad, times in simulated seconds.

The MAVLink adapter (:mod:`sim_bridge.bridge`) drives it — :meth:`Simulation.advance` /
:meth:`Simulation.control_update`, :meth:`Simulation.reset`, the commander's commands — and
reads what it sends from it. Datasets, benches and tests build one directly. Nothing here
imports pymavlink or :mod:`sim_bridge.mavlink_io` (tests/e2e/test_simulation.py checks).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from mavlink_contract.params import KS_CAM_MAX_M, KS_COLL_RADIUS
from sim_bridge.autopilot.commander import Commander, StartState, VehicleView
from sim_bridge.autopilot.mission_store import MissionStore
from sim_bridge.autopilot.navigator import MissionNavigator
from sim_bridge.autopilot.params import ParamStore
from sim_bridge.autopilot.setpoints import OffboardSetpoint
from sim_bridge.battery import Battery
from sim_bridge.camera import Camera, CameraConfig, CameraFrame, encode_depth_png
from sim_bridge.controller import Controller
from sim_bridge.fdm import CG_HEIGHT_ON_GEAR_M, VehicleState
from sim_bridge.vehicle import Vehicle
from sim_bridge.world import World, load_world

__all__ = [
    "GROUND_COLLISION_ID",
    "GROUND_CRASH_DESCENT_M_S",
    "GROUND_CRASH_HORIZONTAL_M_S",
    "Crash",
    "Simulation",
    "SimulationConfig",
    "StartState",
    "episode_seed",
]

GROUND_CRASH_DESCENT_M_S = 1.0
"""Touching the ground faster than this downwards (m/s, NED +z) is a crash."""
GROUND_CRASH_HORIZONTAL_M_S = 0.5
"""… or faster than this horizontally, m/s."""
GROUND_COLLISION_ID = 0
""":attr:`Crash.collision_id` of the ground (obstacles are 1…N, the person 1000)."""


def episode_seed(base_seed: int, episode: int) -> int:
    """World seed of episode ``episode`` in the sequence that starts at ``base_seed``."""
    return (base_seed * 1_000_003 + episode * 7_919 + 1) & 0x7FFFFFFF


@dataclass(frozen=True)
class SimulationConfig:
    """Everything a :class:`Simulation` needs to start."""

    world: str = "simple"
    """World: ``empty``, ``simple``, ``complex`` or the path of a TOML/JSON world file."""
    seed: int = 0
    """World seed (the spec's procedural variation and the first episode); episode *k* after
    it uses :func:`episode_seed` (seed, k) unless a reset names its own seed."""
    camera: CameraConfig = field(default_factory=CameraConfig)
    """Camera resolution, field of view and range."""
    camera_enabled: bool = True
    """The camera is used (its kernels are warmed up; :meth:`Simulation.render` works either
    way)."""
    params: dict[str, float] = field(default_factory=dict)
    """PX4 parameter overrides at start (name → value)."""
    start: StartState = StartState.GROUND
    """How the vehicle starts: on the ground (disarmed), or hovering armed in Hold/Offboard."""
    control_rate_hz: float = 40.0
    """Rate of the commander, world (person), battery and collision updates, Hz; the physics
    runs at 120 Hz inside each."""


@dataclass(frozen=True)
class Crash:
    """A collision that ended the flight (the vehicle is terminated until a reset)."""

    collision_id: int
    """What was hit: obstacle id 1…N, 1000 the person, :data:`GROUND_COLLISION_ID` the
    ground (MAVLink's COLLISION.id)."""
    what: str
    """Human-readable: the obstacle's name, or the ground with the speeds at touchdown."""


class Simulation:
    """One simulated vehicle, its autopilot logic, world and camera on one clock.

    ``Simulation(config)`` builds everything and puts the vehicle in ``config.start`` (no
    episode is counted); :meth:`reset` starts an episode, :meth:`advance` runs it.
    :meth:`warm_up` compiles the numba kernels ahead of the first step.
    """

    def __init__(self, config: SimulationConfig | None = None) -> None:
        self.config = config = config or SimulationConfig()
        self.params = ParamStore(config.params)
        self.vehicle = Vehicle()
        self.missions = MissionStore()
        """The uploaded mission, geofence and rally lists (kept across resets, as PX4 keeps
        them across reboots)."""
        self.commander = Commander(self.params, self.vehicle, navigator=MissionNavigator(
            self.params, self.missions, self.ne_from_geodetic, self.home_alt_amsl_m))
        self.world = World(load_world(config.world, config.seed), config.seed)
        self.camera = Camera(config.camera)
        self.battery = Battery()
        self.time_s = 0.0
        """The simulated clock, s since this simulation was made: advanced only by control
        updates, never reset (a reset takes no time)."""
        self.episode = 0
        """Index of the current episode (0 until the first :meth:`reset`)."""
        self.collision_id: int | None = None
        """What the vehicle hit in this episode (see :attr:`Crash.collision_id`), else None."""
        self._dt_s = 1.0 / config.control_rate_hz
        self.params.set(KS_CAM_MAX_M, config.camera.max_depth_m, force=True)
        self._set_geofence()
        self.apply_params()
        self._place_vehicle(config.start)

    # ------------------------------------------------------------------ setup
    def _set_geofence(self) -> None:
        # PX4's geofence is a circle around home: the circle around the world's square bounds,
        # so that nothing inside the square (or its fence) counts as a breach.
        half = self.world.spec.bounds_half_extent_m or 0.0
        self.params.set("GF_MAX_HOR_DIST", min(half * math.sqrt(2.0), 10000.0), force=True)

    def warm_up(self) -> None:
        """Compile every numba kernel of a step now (seconds on a cold cache): a compile
        inside a loop would stall its first step. Side-effect free: queries only, a throwaway controller, frames rendered
        and encoded but not kept."""
        Controller().update(self.vehicle.kinematics())
        s = self.vehicle.state
        self.world.warm_up()
        if self.config.camera_enabled:
            cfg = self.config.camera
            frame = self.camera.render(self.world, s.position_ned_m, s.quaternion_wxyz)
            encode_depth_png(frame.depth_m, cfg.max_depth_m, cfg.depth_unit_m)

    def set_param(self, name: str, value: float) -> None:
        """Set parameter ``name`` (ParamError if unknown, read-only or out of range) and apply
        it to the vehicle."""
        self.params.set(name, value)
        self.apply_params()

    def apply_params(self) -> None:
        """Map the PX4 parameters onto the controller configuration (limits, m/s, rad)."""
        p = self.params
        self.vehicle.set_config(self.vehicle.config.replace(
            xy_vel_max_m_s=p["MPC_XY_VEL_MAX"],
            z_vel_max_up_m_s=p["MPC_Z_VEL_MAX_UP"],
            z_vel_max_dn_m_s=p["MPC_Z_VEL_MAX_DN"],
            tilt_max_rad=math.radians(p["MPC_TILTMAX_AIR"]),
            yaw_rate_max_rad_s=math.radians(p["MPC_YAWRAUTO_MAX"]),
        ))

    # ----------------------------------------------------------------- episodes
    def reset(self, seed: int | None = None, start: StartState = StartState.HOVER_HOLD,
              episode: int | None = None, layout: int | None = None) -> int:
        """Start an episode: the world rebuilt for ``seed`` (None: the next seed of the
        sequence, :func:`episode_seed`), the vehicle put in ``start`` at the world's start
        pose, the commander with it. ``episode``: the index to record (None: the next one).
        Takes no simulated time. Returns the seed used.

        ``layout``: the layout seed — the spec is rebuilt by ``load_world(config.world,
        layout)`` when it differs from the current spec's seed (a new :class:`World`; the
        camera repacks its geometry on the next render, as it keys it on the spec object);
        None or the current one: the same World, only reset for ``seed``. For ``simple`` and
        ``complex`` the layout seed places the obstacles; ``empty`` has none. A world *file*
        keeps its obstacles (it has no procedural part, and it is read again): its layout
        seed only becomes the spec seed mixed into every episode's draws (a randomised start,
        varied lighting, the person), so a file's episode is (layout, seed), as a built-in
        world's. The layout stays for later resets that give none. Same (layout, seed) →
        the same episode, whatever was flown before (:meth:`World.reset` draws from the spec
        seed and ``seed`` alone). A rebuild (spec, World, its first episode) takes ≈ 1 ms for
        ``simple`` and ≈ 12 ms for ``complex`` (median of 20, wall, on 2 cores shared with
        other work — 0.8–1.6 ms and 12–18 ms over runs, complex ≈ 8.5 ms of CPU; nearly all
        of it ``complex``'s rejection-sampled placement in ``load_world``); the camera's repack
        at the next render adds 0.04 / 0.3 ms. A reset that keeps its layout does none of it.
        A world file that can no longer be read raises WorldFileError before anything
        changes."""
        if seed is None:
            seed = episode_seed(self.config.seed, self.episode + 1)
        new_world = None
        if layout is not None and int(layout) != self.world.spec.seed:
            new_world = World(load_world(self.config.world, int(layout)), seed)
        self.episode = self.episode + 1 if episode is None else int(episode)
        if new_world is None:
            self.world.reset(seed)
        else:  # World() has reset itself for seed: the same state as world.reset(seed)
            self.world = new_world
            self._set_geofence()
        self._place_vehicle(start)
        return seed

    def _place_vehicle(self, start: StartState) -> None:
        start_pose = self.world.start
        pos = tuple(float(v) for v in start_pose.position_ned_m)
        yaw = float(start_pose.yaw_rad)
        airborne = start is not StartState.GROUND
        if not airborne:
            pos = (pos[0], pos[1], 0.0)
        self.vehicle.reset(pos, yaw, airborne=airborne)  # armed iff airborne, crash cleared
        self.collision_id = None
        self.commander.reset(start, self.view())

    @property
    def reset_prepared(self) -> bool:
        """What the next :meth:`reset` needs is loaded (see :meth:`prepare_reset`)."""
        return self.vehicle.reset_prepared

    def prepare_reset(self) -> bool:
        """Load the next reset's JSBSim instance now (≈ 2.7 ms), for a caller with idle time;
        the reset is bit-for-bit the same. True if it loaded something."""
        return self.vehicle.prepare_reset()

    # ------------------------------------------------------------------ reading
    def view(self) -> VehicleView:
        """What the commander sees of the vehicle now (NED, SI; the simulated clock)."""
        k = self.vehicle.kinematics()
        return VehicleView(
            time_s=self.time_s,
            position_ned_m=(k[0], k[1], k[2]),
            velocity_ned_m_s=(k[3], k[4], k[5]),
            yaw_rad=k[8],
            landed=bool(self.vehicle.landed),
        )

    def ne_from_geodetic(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        """(north, east) m from home of a latitude and longitude in degrees (the vehicle's own
        local tangent plane, the one GLOBAL_POSITION_INT reports)."""
        return self.vehicle.fdm.ned_from_geodetic(lat_deg, lon_deg)

    @property
    def home_alt_amsl_m(self) -> float:
        """Home's (and the ground's) altitude above mean sea level, m."""
        return self.vehicle.fdm.home.alt_amsl_m

    @property
    def state(self) -> VehicleState:
        """The vehicle's full state now (SI, NED/FRD; its ``time_s`` is the episode's time)."""
        return self.vehicle.state

    @property
    def episode_time_s(self) -> float:
        """Simulated time since the last reset, s."""
        return self.vehicle.time_s

    @property
    def crashed(self) -> bool:
        """The vehicle crashed in this episode (the vehicle's state)."""
        return self.vehicle.killed

    def render(self, position_ned_m=None, quaternion_wxyz=None) -> CameraFrame:
        """Depth and RGB from one pose and scene: the vehicle's (default) or the given one
        (m NED, attitude quaternion w x y z rotating FRD into NED)."""
        if position_ned_m is None or quaternion_wxyz is None:
            s = self.vehicle.state
            position_ned_m, quaternion_wxyz = s.position_ned_m, s.quaternion_wxyz
        return self.camera.render(self.world, position_ned_m, quaternion_wxyz)

    # ---------------------------------------------------------------- stepping
    def on_setpoint(self, setpoint: OffboardSetpoint) -> None:
        """An offboard setpoint arrived now (it stays fresh for COM_OF_LOSS_T)."""
        self.commander.on_setpoint(setpoint, self.time_s)

    def advance(self, duration_s: float) -> list[Crash]:
        """Advance by ``duration_s`` in control updates of 1/``control_rate_hz`` (at least
        one); the crashes on the way (at most one: a crashed vehicle cannot crash again)."""
        dt = self._dt_s
        n = max(1, int(round(duration_s / dt)))
        crashes = []
        update = self.control_update
        for _ in range(n):
            crash = update()
            if crash is not None:
                crashes.append(crash)
        return crashes

    def control_update(self) -> Crash | None:
        """One control update of 1/``control_rate_hz``: the commander's target, the vehicle
        tracking it (physics at 120 Hz), the clock, the battery, the world (the person walks)
        and the vehicle's contact with it. Returns the crash, if this update had one."""
        dt = self._dt_s
        cmd = self.commander
        vehicle = self.vehicle
        before = self.view()
        target = cmd.update(before)
        vehicle.advance(target, dt)
        self.time_s += dt
        self.battery.update(dt, vehicle.armed)
        k = vehicle.kinematics()
        crashed = vehicle.killed
        # the world's step and the vehicle's contact (at the CG, NED m) in one call
        hit = self.world.update(dt, (k[0], k[1], k[2]), k[8],
                                None if crashed else (k[0], k[1], k[2] - CG_HEIGHT_ON_GEAR_M),
                                self.params[KS_COLL_RADIUS])
        if crashed:
            return None
        return self._check_collision(hit, before.velocity_ned_m_s)

    def _check_collision(self, hit, velocity_before_m_s: tuple[float, float, float]
                         ) -> Crash | None:
        """Obstacles and the person (``hit``: the world's contact at the CG, or None); the
        ground by the speed just before contact (m/s NED)."""
        what = None
        if hit is not None:
            self.collision_id = int(hit.id)
            what = hit.name
        elif self.vehicle.on_ground:
            vx, vy, vz = velocity_before_m_s
            if vz > GROUND_CRASH_DESCENT_M_S or math.hypot(vx, vy) > GROUND_CRASH_HORIZONTAL_M_S:
                self.collision_id = GROUND_COLLISION_ID
                what = f"ground at {vz:.1f} m/s down, {math.hypot(vx, vy):.1f} m/s across"
        if what is None:
            return None
        self.commander.crash(what)  # flight termination: the vehicle's motors cut for good
        return Crash(self.collision_id, what)

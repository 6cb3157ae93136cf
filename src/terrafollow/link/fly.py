"""Companion-computer runtime: fly a mission on a real ArduCopter in GUIDED over MAVLink 2.

Every control period (0.2 s) ``fly`` drains the socket without blocking
(:mod:`~terrafollow.link.session`), checks the safety conditions
(:mod:`~terrafollow.link.supervision`), runs the same
controller as the simulator (the paper's or the preview controller, built from ``FlyConfig.controller``) and sends one hard-limited
velocity-only SET_POSITION_TARGET_GLOBAL_INT (:mod:`~terrafollow.link.streaming`), logging each tick
(:mod:`~terrafollow.link.recorder`). It ends with one of the exit codes of
:mod:`~terrafollow.link.outcome` and a one-line reason.

The autopilot's wind estimate (WIND, :mod:`~terrafollow.link.wind`) is logged every tick; the preview
controller re-plans its speed for it when it moves far enough from the wind planned for
(``PreviewController.set_wind``, a few ms of the period), the paper's controller keeps its one speed.

A safety stop (exit 13) zeroes the horizontal velocity, climbs to a safe height if below it, never
descends, holds for ``stop_hold_s`` and until the climb is done, and on low battery then switches to LAND.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import replace
from typing import NoReturn

import numpy as np

from terrafollow.control import Observation, Route
from terrafollow.control.configuration import FlightConfiguration, configure_flight, legs_for_wind
from terrafollow.control.wind_speed import changed
from terrafollow.errors import TerrafollowError
from terrafollow.geodesy import LocalFrame
from terrafollow.link.altitude_check import AltitudeCrossCheck
from terrafollow.link.autopilot import (
    ARDUCOPTER_DEFAULTS,
    GPS_FIX_TYPE_3D,
    GPS_FIX_WAIT_S,
    vehicle_params_from_autopilot,
    with_gnss_fix,
)
from terrafollow.link.config import FlyConfig
from terrafollow.link.limits import CommandLimits
from terrafollow.link.mav import mavlink
from terrafollow.link.outcome import EXIT_PREFLIGHT_REFUSED, EXIT_SAFETY_STOP, FlightStop, FlyResult
from terrafollow.link.rangefinder import FusionReport, RangefinderLink
from terrafollow.link.recorder import FlightRecorder
from terrafollow.link.retarget import ControlSocket, GcsMissionWatcher, Retargeter, RouteRequest, from_current_position
from terrafollow.link.runner import run_flight
from terrafollow.link.sensing import LagEstimator
from terrafollow.link.session import Printer, Session
from terrafollow.link.streaming import CommandStream
from terrafollow.link.supervision import SafetyStop, Sample, Supervisor, check_pilot
from terrafollow.link.takeoff import enter_flight, land
from terrafollow.link.status import Status, StatusDisplay
from terrafollow.link.watchdog import (
    PROGRESS_STEP_M,
    ProgressWatchdog,
    along_route_m,
    headway_bound_s,
    progress_bound_s,
)
from terrafollow.link.wind import WIND_PARAMS, WindLink, estimates_wind
from terrafollow.vehicle.params import VehicleParams
from terrafollow.vehicle.profiles import assumed_vehicle_note, vehicle_profile


def _refusal(verdict) -> str:
    return "; ".join(f.message for f in verdict.errors) or "; ".join(str(f) for f in verdict.reasons)


def fly(terrain, mission, config: FlyConfig, out: Printer = print,
        preflight: Callable[..., object] | None = None, status: StatusDisplay | None = None,
        on_configured: Callable[[FlightConfiguration, CommandLimits], None] | None = None) -> FlyResult:
    """Fly ``mission`` over ``terrain`` (a :class:`~terrafollow.terrain.Terrain`) on the autopilot at
    ``config.connect``; returns how it ended. Never raises for link or vehicle trouble: those end
    with an exit code; bad input raises a TerrafollowError before anything is sent. ``status``
    shows each control tick (:mod:`~terrafollow.link.status`; None: nothing); ``on_configured`` is
    called once with what the flight applies (controller as built, vehicle, hard limits), before take-off."""
    if preflight is None:
        from terrafollow.safety.preflight import check_mission as preflight
    runner = _Flight(terrain, mission, config, out, preflight, status, on_configured)
    return runner.run()


class _Flight:
    """One flight: set-up against the vehicle, then the control loop, composed of a session, a
    command stream, a supervisor and a recorder."""

    def __init__(self, terrain, mission, config: FlyConfig, out: Printer, preflight,
                 status: StatusDisplay | None = None, on_configured=None) -> None:
        self.terrain = terrain
        self.on_configured = on_configured
        self.mission = mission
        self.config = config
        self.out = out
        self.preflight = preflight
        self.status = status
        self.frame = LocalFrame(float(mission.lat_deg[0]), float(mission.lon_deg[0]))
        self.route = Route.from_mission(mission, self.frame)
        self.session = Session(config, out)
        self.stream = CommandStream(self.session, config.controller.period_s)
        self.recorder = FlightRecorder(config.controller.period_s, config.altitude_source)
        self.vehicle: VehicleParams | None = None
        self.configuration: FlightConfiguration | None = None
        self.controller_params = None  # the controller as built (configure_flight), then as flown
        self.speed_mps: float | None = None
        self.reach_mps = math.nan
        self.ground_home_m = math.nan
        self.limits = config.limits
        self.terrain_service = None
        self.sensing = LagEstimator()
        self.session.listeners.append(self.sensing.handle)
        self.lag_measured_s: float | None = None
        self._lag_revision = -1
        self.rangefinder = None
        if config.rangefinder_rate_hz is not None:
            self.rangefinder = RangefinderLink(self.session.now, lambda: self.session.tel.boot_ms, out,
                                               config.rangefinder_rate_hz, config.rangefinder_stale_s,
                                               config.rangefinder_beam)
            self.session.listeners.append(self.rangefinder.handle)
        self.wind_link = None
        self.wind_trusted = False
        if config.wind_rate_hz is not None:
            self.wind_link = WindLink(self.session.now, out, config.wind_rate_hz, config.wind_stale_s)
            self.session.listeners.append(self.wind_link.handle)
        self.fusion_report = FusionReport(out)

    # -------------------------------------------------------------- top level
    def run(self) -> FlyResult:
        code, reason = run_flight(self, self._fly, "terrafollow fly")
        return FlyResult(code, reason, self.recorder.rows, self.stream.timing(), self.vehicle, self.speed_mps,
                         self.config.log_path, self.config.tlog_path, self.lag_measured_s, self.controller_params)

    def _fly(self) -> str:
        self._prepare()
        self._control_loop()
        if self.config.land:
            land(self.stream, "mission complete")
            return "mission complete; landing (LAND)"
        return "mission complete; holding position (zero velocity)"

    # -------------------------------------------------------------- set-up
    def _prepare(self) -> None:
        cfg, s = self.config, self.session
        s.set_up(cfg.set_params)
        if self.rangefinder is not None:
            self.rangefinder.request(s)
        s.wait_position_estimate(cfg.arm_timeout_s)
        if self.wind_link is not None:
            self._request_wind()
        self._configure_from_vehicle()
        self._preflight()
        self.ctrl = self._warm_controller()
        enter_flight(s, cfg, self.limits)
        self._sensing_lag(self.ctrl)
        self._home()
        self.recorder.open(cfg.log_path)

    def _configure_from_vehicle(self) -> None:
        cfg, s = self.config, self.session
        base = cfg.vehicle if cfg.vehicle is not None else vehicle_profile(None)
        if cfg.vehicle is None:
            self.out(assumed_vehicle_note(base))
            # the EKF reports a position a few seconds before GPS_RAW_INT reports its fix; arming needs the fix anyway
            s.wait(lambda: (s.tel.gps_fix_type or 0) >= GPS_FIX_TYPE_3D, GPS_FIX_WAIT_S)
            base, note = with_gnss_fix(base, s.tel.gps_fix_type)
            if note:
                self.out(note)
        vehicle = vehicle_params_from_autopilot({**ARDUCOPTER_DEFAULTS, **s.tel.params}, base=base)
        lim = cfg.limits
        courses, alts = legs_for_wind(self.terrain, self.mission, cfg.controller.target_agl_m, cfg.wind)
        conf = configure_flight(cfg.controller, vehicle, s.tel.amsl_alt_m, speed_margin=cfg.speed_margin,
                                max_horizontal_mps=lim.max_horizontal_mps, max_climb_mps=lim.max_climb_mps,
                                max_descent_mps=lim.max_descent_mps, require_leg=True, wind=cfg.wind,
                                leg_courses_deg=courses, leg_alts_amsl_m=alts)
        for note in conf.notes:
            self.out(f"note: {note}")
        self.configuration = conf
        self.vehicle, self.speed_mps, self.reach_mps = conf.vehicle, conf.speed_mps, conf.reach_mps
        self.controller_params = conf.params
        self.limits = replace(lim, max_horizontal_mps=min(lim.max_horizontal_mps, conf.speed_mps))
        if self.on_configured is not None:
            self.on_configured(conf, self.limits)

    def _request_wind(self) -> None:
        """Ask for WIND, and read whether the autopilot's EKF estimates the wind at all (drag fusion or airspeed):
        ArduCopter's otherwise reports still air, which is logged but not planned for."""
        s = self.session
        for name in WIND_PARAMS:
            s.ep.send(s.ep.conn.mav.param_request_read_encode(s.ep.target_system, s.ep.target_component,
                                                             name.encode(), -1))
        s.wait(lambda: all(name in s.tel.params for name in WIND_PARAMS), 1.0)   # one wait: an emulator answers none
        able = estimates_wind(s.tel.params)
        self.wind_trusted = able is not False
        if not self.wind_trusted:
            self.out("wind estimate: the autopilot's EKF does not estimate the wind (EK3_DRAG_BCOEF_X/Y and "
                     "EK3_DRAG_MCOEF 0, no airspeed sensor): WIND is logged, the speed is planned for "
                     + ("--wind" if self.config.wind is not None else "still air"))
        self.wind_link.request(s)

    def _replan_wind(self, ctrl, row: dict) -> None:
        """The wind estimate into the log row, and into the preview's speed plan when it moved far enough."""
        wind = self.wind_link.estimate() if self.wind_link is not None else None
        row["wind_speed_mps"] = math.nan if wind is None else wind.speed_mps
        row["wind_from_deg"] = math.nan if wind is None else wind.from_deg
        if wind is None or not self.wind_trusted or not hasattr(ctrl, "set_wind") or not changed(ctrl.wind, wind):
            return
        was = ctrl.wind
        if was is not None:  # WIND has no turbulence: the forecast's stays planned for
            wind = replace(wind, turbulence_mps=was.turbulence_mps)
        ctrl.set_wind(wind)
        self.out(f"wind estimate {wind.speed_mps:.1f} m/s from {wind.from_deg:.0f} deg: speed re-planned (was planned "
                 + ("for still air)" if was is None else f"for {was.speed_mps:.1f} m/s from {was.from_deg:.0f} deg)"))

    def _preflight(self) -> None:
        verdict = self._verdict(self.mission)
        for finding in verdict.reasons:
            self.out(f"pre-flight: {finding.line()}")
        if verdict.ok:
            self.out("pre-flight check: ok")
            return
        reasons = _refusal(verdict)
        if self.config.force:
            self.out(f"pre-flight check REFUSED the mission, flying anyway (--force): {reasons}")
            return
        raise FlightStop(EXIT_PREFLIGHT_REFUSED, f"pre-flight check refused the mission: {reasons}")

    def _verdict(self, mission):
        """The pre-flight check of ``mission`` with this flight's controller, limits and vehicle."""
        from terrafollow.safety.flight_check import check_flight

        return check_flight(self.terrain, mission, self.configuration,
                            ceiling_agl_m=self.limits.ceiling_agl_m, min_clearance_m=self.limits.min_clearance_m,
                            preflight=self.preflight)

    def _retargeter(self) -> Retargeter | None:
        cfg = self.config
        if cfg.control_socket is None and not cfg.follow_gcs_missions:
            return None
        watcher = None
        if cfg.follow_gcs_missions:
            self.session.stream(mavlink.MAVLINK_MSG_ID_MISSION_CURRENT, 1.0)  # its total shows a new mission
            watcher = GcsMissionWatcher(self.session.now, self.out)
            self.session.components.append(watcher)
        control = ControlSocket(cfg.control_socket) if cfg.control_socket is not None else None
        return Retargeter(watcher, control)

    def _retarget(self, request: RouteRequest, ctrl, lat: float, lon: float):
        """The controller for ``request``'s route from here if it passes the pre-flight check, else ``ctrl``."""
        try:
            remaining = from_current_position(request.mission, lat, lon)
            verdict = self._verdict(remaining)
        except TerrafollowError as exc:
            verdict, why = None, str(exc)
        if verdict is None or not verdict.ok:
            why = _refusal(verdict) if verdict is not None else why
            self.out(f"new route from {request.source} REFUSED, keeping the current one: {why}")
            request.reply(f"refused: {why}")
            return ctrl
        self.out(f"new route from {request.source}: {len(request.mission.waypoints)} waypoints, "
                 f"{remaining.length_m:.0f} m from here; pre-flight check ok, following it")
        request.reply(f"accepted: {len(request.mission.waypoints)} waypoints, {remaining.length_m:.0f} m from here")
        return self._controller(Route.from_mission(remaining, self.frame))

    def _controller(self, route: Route):
        """This flight's controller (paper or preview) on ``route``."""
        return self.controller_params.build(route, self.terrain.local_ground(self.frame), 1, vehicle=self.vehicle,
                                            cell_m=self.terrain.cell_size_m)

    def _home(self) -> None:
        lat, lon, alt = self.session.request_home()
        try:
            self.ground_home_m = float(self.terrain.height_m(lat, lon))
        except TerrafollowError as exc:
            raise FlightStop(EXIT_PREFLIGHT_REFUSED, f"home {lat:.7f}, {lon:.7f} has no DEM height: {exc}") from None
        self.out(f"home {lat:.7f}, {lon:.7f}: DEM ground {self.ground_home_m:.1f} m, autopilot home altitude "
                 f"{alt:.1f} m AMSL; altitude source: {self.config.altitude_source}"
                 + (" (DEM at home + relative altitude)" if self.config.altitude_source == "relative" else ""))

    # -------------------------------------------------------------- flight
    def _altitude(self) -> float:
        tel = self.session.tel
        if self.config.altitude_source == "relative":
            return self.ground_home_m + tel.relative_alt_m
        return tel.amsl_alt_m

    def _write(self, row: dict, w_start: float) -> None:
        self.recorder.write(row, *self.stream.finish_tick(w_start))
        if self.status is not None:
            wp = int(row.get("waypoint_index", 0))
            self.status.tick(Status(
                t_s=float(row["t_s"]), waypoint=wp, waypoints=len(self.route.waypoints_m),
                along_m=along_route_m(self.route, wp, float(row["east_m"]), float(row["north_m"])),
                route_m=self.route.length_m, agl_m=float(row["agl_m"]), error_m=float(row["error_m"]),
                speed_mps=math.hypot(float(row["v_east_mps"]), float(row["v_north_mps"])),
                speed_cmd_mps=math.hypot(float(row["v_cmd_east_mps"]), float(row["v_cmd_north_mps"])),
                v_up_mps=float(row["v_up_mps"]), link_age_s=float(row["telemetry_age_s"]), state=str(row["state"]),
                detail="stopped to climb/descend" if row.get("horizontal_stop") else str(row.get("limit", ""))))

    def _warm_controller(self):
        """The flight's controller, built and stepped once at the first waypoint (then reset) before arming:
        numba compiles or loads its kernels, and the preview controller plans, on a cold cache for ~10 s,
        which in the loop would stall the first periods after take-off."""
        ctrl = self._controller(self.route)
        east, north = (np.array([v]) for v in self.route.waypoints_m[0][:2])
        ground, _ = self.terrain.local_ground(self.frame)(east, north)
        agl = float(np.max(np.asarray(self.controller_params.target_agl_m, float)))
        ctrl.step(Observation(east, north, np.asarray(ground, float) + agl))
        ctrl.reset()
        return ctrl

    def _sensing_lag(self, ctrl) -> None:
        """The altitude's lag measured so far (:mod:`~terrafollow.link.sensing`) into the preview controller,
        after the take-off and whenever another climb has refined it; a ``sensing_lag_s`` the user gave wins."""
        if self.sensing.revision == self._lag_revision:
            return
        first = self._lag_revision < 0
        self._lag_revision = self.sensing.revision
        measured = self.sensing.estimate()
        given = getattr(self.config.controller, "sensing_lag_s", None)
        if measured is None:
            if first:
                default = self.vehicle.sensing_delay_s + self.vehicle.sensing_lag_s
                self.out("altitude lag not measured yet (too little climbing): "
                         + (f"the controller uses the given {np.asarray(given).tolist()} s" if given is not None else
                            f"the preview uses the vehicle's {default:.3f} s" if self.controller_params.name == "preview"
                            else "the paper's controller does not use it"))
            return
        previous, self.lag_measured_s = self.lag_measured_s, measured.lag_s
        if not first and previous is not None and abs(measured.lag_s - previous) < 0.01:
            return
        if given is not None:
            use = f"the given sensing_lag_s {np.asarray(given).tolist()} s wins"
        elif self.controller_params.name == "preview":  # an altitude ahead of the climb rate is not lagging
            lag = max(measured.lag_s, 0.0)
            ctrl.set_sensing_lag(lag)
            self.controller_params = replace(self.controller_params, sensing_lag_s=lag)
            use = f"the preview uses {lag:.3f} s"
        else:
            use = "the paper's controller does not use it"
        self.out(f"altitude lag behind the climb measured: {measured.line()}; {use}")

    def _control_loop(self) -> None:
        ctrl = self.ctrl
        sup = self.supervisor = Supervisor(self.config, self.terrain, self.frame, self.vehicle, self.reach_mps)
        lean_bound = None if self.config.progress_timeout_s is not None else headway_bound_s(self.config.telemetry_hold_s)
        watchdog = ProgressWatchdog(self.route, self._progress_bound_s(), self.vehicle.angle_max_deg, lean_bound)
        sup.checks += [watchdog.ground_contact, watchdog.on_ground, AltitudeCrossCheck().check]
        sup.command_checks.append(watchdog.no_progress)
        retarget = self._retargeter()
        self.session.measure_clock_from_here()
        try:
            self._follow(ctrl, sup, watchdog, retarget)
        finally:
            if retarget is not None:
                retarget.close()

    def _follow(self, ctrl, sup, watchdog, retarget) -> None:
        s, stream = self.session, self.stream
        t0 = stream.start()
        self.out(f"following the mission: {self.mission.length_m:.0f} m at up to {self.speed_mps:.1f} m/s, "
                 f"{float(np.max(np.asarray(self.controller_params.target_agl_m))):g} m above ground; "
                 f"safety stop after {watchdog.bound_s:.0f} s without progress"
                 + (f" ({watchdog.lean_bound_s:.0f} s at the lean limit)" if watchdog.lean_bound_s is not None else ""))
        while True:
            w_start = stream.wait_tick()
            s.pump()
            self._sensing_lag(ctrl)
            now = s.now()
            t = now - t0
            stop = sup.check_link(s.tel, now, t)
            if stop is not None:
                self._safety_stop(stop)
            tel = s.tel
            for request in retarget.poll() if retarget is not None else ():
                new = self._retarget(request, ctrl, tel.lat_deg, tel.lon_deg)
                if new is not ctrl:
                    ctrl = new
                    self.route = ctrl.route
                    # reversing onto the new route: stop from the commanded speed and regain it
                    watchdog.restart(ctrl.route, grace_s=2.0 * self.speed_mps / self.vehicle.wpnav_accel_mps2)
            east, north = (float(v) for v in self.frame.to_local(tel.lat_deg, tel.lon_deg))
            sample = Sample(tel, t, east, north, self._altitude(), sup.ground_under(east, north), now - tel.position_t)
            row = self.recorder.row(tel, t, east, north, sample.alt_m, sample.ground_m, sample.age_s)
            range_m = None if self.rangefinder is None else np.array([self.rangefinder.range_m()])
            row["range_m"] = math.nan if range_m is None else float(range_m[0])
            self._replan_wind(ctrl, row)
            if sup.stale(sample):
                stream.send(0.0, 0.0, 0.0)
                row.update(state="hold", limit="stale telemetry")
                self._write(row, w_start)
                continue
            stop = sup.check(sample)
            if stop is None:
                beam = (None, None) if range_m is None else (np.array([self.rangefinder.beam_east_m]),
                                                             np.array([self.rangefinder.beam_north_m]))
                cmd = ctrl.step(Observation(np.array([east]), np.array([north]), np.array([sample.alt_m]), range_m, *beam))
                self.fusion_report(getattr(ctrl, "fusion_status", None))
                stop = sup.check_command(sample, cmd)
            if stop is not None:
                self._write(row, w_start)
                self._safety_stop(stop)
            agl = None if sample.ground_m is None else sample.alt_m - sample.ground_m
            lim = stream.send_limited(float(cmd.v_east_mps[0]), float(cmd.v_north_mps[0]), float(cmd.v_up_mps[0]),
                                      agl, self.limits)
            row.update(error_m=float(cmd.error_m[0]), reference_m=float(cmd.reference_m[0]),
                       v_cmd_east_mps=lim.v_east_mps, v_cmd_north_mps=lim.v_north_mps, v_cmd_up_mps=lim.v_up_mps,
                       waypoint_index=float(cmd.waypoint_index[0]), horizontal_stop=float(cmd.horizontal_stop[0]),
                       cross_track_m=float(cmd.cross_track_m[0]), limit=";".join(lim.reasons))
            if bool(cmd.complete[0]):
                stream.send(0.0, 0.0, 0.0)
                row.update(state="complete", v_cmd_east_mps=0.0, v_cmd_north_mps=0.0, v_cmd_up_mps=0.0)
                self._write(row, w_start)
                return
            self._write(row, w_start)

    def _progress_bound_s(self) -> float:
        """The no-progress bound from the slowest speed planned: the preview's plan (in a headwind, or on a steep
        stretch, it crawls well below the speed cap), else the commanded speed."""
        cfg = self.config
        if cfg.progress_timeout_s is not None:
            return cfg.progress_timeout_s
        speed = self.speed_mps
        if hasattr(self.ctrl, "plan"):
            plan = self.ctrl.plan()
            d = plan.distance_m
            inner = plan.speed_mps[(d > PROGRESS_STEP_M) & (d < d[-1] - PROGRESS_STEP_M)]
            if inner.size and np.min(inner) > 0:
                speed = min(speed, float(np.min(inner)))
        return progress_bound_s(speed, self.vehicle.wpnav_accel_mps2, cfg.telemetry_hold_s)

    def _safety_stop(self, stop: SafetyStop) -> NoReturn:
        """Zero horizontal velocity; climb to a safe height if below it (never descend): the wanted height
        above the higher of the ground where the stop began and the ground under the vehicle as it brakes
        (up a slope it rises); hold for ``stop_hold_s`` and, unless it lands next, until the climb is done (at
        most twice the climb at ``clearance_climb_mps``); exit 13."""
        cfg, s, stream = self.config, self.session, self.stream
        agl_target = float(np.max(np.asarray(self.controller_params.target_agl_m, float)))
        altitude = stop.altitude_m or (lambda _tel, autopilot_m: autopilot_m)
        alt = altitude(s.tel, self._altitude())
        safe_alt = max(alt, stop.ground_m + agl_target) if stop.ground_m is not None else alt
        self.out(f"SAFETY STOP: {stop.reason}; holding"
                 + (f", climbing to {safe_alt:.0f} m" if safe_alt > alt + 0.5 else ""))
        period = self.controller_params.period_s
        t_end = stream.start() + cfg.stop_hold_s
        t_limit = t_end
        while True:
            w_start = stream.wait_tick(skip_missed=False)
            s.pump()
            check_pilot(s.tel)
            tel = s.tel
            fresh = s.now() - tel.position_t <= cfg.telemetry_hold_s
            alt = altitude(tel, self._altitude())
            east, north = (float(v) for v in self.frame.to_local(tel.lat_deg, tel.lon_deg))
            ground = self.supervisor.ground_under(east, north)
            if fresh and ground is not None:
                safe_alt = max(safe_alt, ground + agl_target)
            climbing = alt < safe_alt - 0.5
            t_limit = max(t_limit, t_end + 2.0 * (safe_alt - alt) / self.limits.clearance_climb_mps)
            if s.now() >= t_end and (stop.land or not climbing or s.now() >= t_limit):
                break
            v_up = 0.0
            if fresh and climbing:
                v_up = min(self.limits.max_climb_mps, max(self.limits.clearance_climb_mps, 0.5 * (safe_alt - alt)))
            stream.send(0.0, 0.0, v_up)
            row = self.recorder.row(tel, float(self.recorder.last_row.get("t_s", 0.0)) + period, east, north, alt,
                                    ground, s.now() - tel.position_t)
            row.update(v_cmd_up_mps=v_up, state="stop", limit=stop.reason[:60])
            self._write(row, w_start)
        if stop.land:
            land(stream, stop.reason)
            raise FlightStop(EXIT_SAFETY_STOP, f"safety stop: {stop.reason}; landing (LAND)")
        raise FlightStop(EXIT_SAFETY_STOP, f"safety stop: {stop.reason}; vehicle holding in GUIDED, pilot to take over")

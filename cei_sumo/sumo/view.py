"""Watch a CEI driver think: a sumo-gui view that follows the merge and draws plans, beliefs, risk.

Everything here goes through the bridge's backend (``traci`` for sumo-gui; the module object or
connection the bridge holds) and only *reads* the drivers (``plan_states``, ``emergency_last``,
``last_belief``, the trace row's risk parts): a run with a view is the same run as without.

**The view.** :meth:`MergeView.follow` centres sumo-gui's view on the vehicles of interest and
zooms so that all of them fit with ``margin_behind_m`` / ``margin_ahead_m`` around them, with
at least ``min_width_m`` of road across the window, within ``min_px_per_m`` .. ``max_px_per_m``
(a 4.4 m x 1.8 m car covers at least ~790 px, whatever the window size; in a 1280 px window
110-127 m of road are shown). The width follows the vehicles
at once when they draw apart and shrinks back slowly (``shrink_per_step``), so the picture does
not pump. The view is rotated so that the driving direction points to the right.

**What is drawn** (the legend in docs/getting-started/watching.md), per CEI driver, in its role
colour (merging orange, through blue; :data:`cei_sumo.control.controller.PAIR_COLOURS`; in a run
or replay, a SUMO-driven vehicle of the pair gets its role colour too):

- **plan**: a line through the planned centre positions (merge frame ``plan_states[1:]``, every
  ``plan_stride`` th point) over its whole horizon, in a darker shade of the role colour,
  redrawn every step (so on every replan); the merging driver's line 0.2 m right of the planned
  centres, the through driver's 0.2 m left, so that two plans in one lane both stay visible;
  an **emergency plan** is drawn red and thicker;
- **belief** about each perceived vehicle at ``lookahead_s`` (1, 2, 3 s): per lane whose weight
  ``gamma >= min_gamma`` a translucent bar from ``mu - sigma`` to ``mu + sigma`` along the lane
  (opacity grows with ``gamma``, eqs. 3-7) and a dark cross tick at ``mu``; the merging driver's bars
  lie on the right half of a lane, the through driver's on the left half;
- **perceived risk** ``max(R_col, R_bound, R_cross)`` of the executed plan against ``rho``
  (eqs. 8-10): a gauge beside the vehicle (outside, on its own side), an outlined box whose
  length stands for ``1.5 rho`` with a black tick at ``rho``, filled up to ``R``: green while
  ``R <= 0.75 rho`` (the planner's bound), amber up to ``rho``, red above (a replan).

Network coordinates come from the merge frame through :func:`to_net` only (one place to re-point
when the frame changes). Every polygon and POI this view adds has an id starting with
``cei-view:``; :meth:`MergeView.forget` removes one vehicle's, :meth:`MergeView.close` all.

**Frames.** With ``record_dir``, :meth:`MergeView.after_place` asks sumo-gui for a screenshot
every ``record_every`` steps (``gui.screenshot``: written at the end of the next simulation
step), named ``frame_<step>.png``.

**A hung sumo-gui.** sumo-gui 1.28 sometimes never finishes a simulation step while it is
driven through TraCI and drawn to: seen twice here in ~30 runs on a machine loaded 4-5x over its
cores, once recording, once only watching; both times its main and simulation threads spin in
FOX's locking code (gdb), a deadlock inside sumo-gui (compare eclipse-sumo/sumo#10874, open).
To make it rarer the view sends few commands: camera and drawings every ``update_every`` steps
(and on every frame), colours and widths only when they change. To recover, a watchdog thread
kills the sumo-gui process when no step has come back for ``hang_timeout_s`` of wall time (a
liveness guard only: it never changes a result); the run then fails and :func:`take_hang` says
why, so that the command can run it again (a run is a function of its configuration). The
plugin's view (a user's own sumo-gui) has no watchdog.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

VIEW_ID = "View #0"
PREFIX = "cei-view:"
ROLE_COLOURS = {"merge": (255, 140, 0), "through": (30, 110, 255)}
"""Role colours (RGB): the vehicles' (controller.PAIR_COLOURS); beliefs are drawn in them, translucent."""
PLAN_COLOURS = {"merge": (190, 80, 0), "through": (0, 50, 170)}
"""Plan lines: a darker shade of the role colour (a line is never mistaken for the vehicle)."""
PLAN_OFFSET_M = {"merge": 0.2, "through": -0.2}
"""Plan lines are drawn this far to the right (+x) / left of the planned centres, m: two plans in
one lane lie side by side instead of one hiding the other."""
EMERGENCY_COLOUR = (220, 0, 0)
RISK_COLOURS = ((40, 170, 60), (245, 190, 0), (220, 0, 0))
"""Risk gauge fill: ``R <= 0.75 rho`` (planning bound), ``<= rho``, ``> rho``."""
CANVAS_MARGIN_PX = 10
"""sumo-gui's drawing area is this much narrower than its window (frames: ~W-10 x H-186 px)."""
LAYER = 10
"""Shape layer of the drawings (above the road; sumo-gui draws vehicles above shapes)."""


def parse_window(text: str) -> tuple[int, int]:
    """``"1280x720"`` -> ``(1280, 720)``; raises ``ValueError`` naming the expected form."""
    w, sep, h = str(text).lower().partition("x")
    try:
        size = (int(w), int(h))
    except ValueError:
        size = None
    if not sep or size is None or min(size) < 100 or max(size) > 8000:
        raise ValueError(f"expected WIDTHxHEIGHT in pixels (each 100..8000), e.g. 1280x720, got {text!r}")
    return size


@dataclass(frozen=True)
class ViewOptions:
    """How the view looks and what it records. Lengths in m, times in s, sizes in px."""

    window_px: tuple[int, int] = (1280, 720)
    """sumo-gui window (and screenshot) size, px."""
    record_dir: str | None = None
    """Folder for PNG frames (``None``: no frames)."""
    record_every: int = 5
    """A frame every this many simulation steps."""
    follow: bool = True
    """Centre and zoom the view on the vehicles (off in a user's own sumo-gui by default)."""
    min_width_m: float = 110.0
    """Least road length shown across the window (unless ``max_px_per_m`` forbids), m."""
    min_px_per_m: float = 10.0
    """Farthest zoom, px per m: a 4.4 m x 1.8 m car still covers ~790 px."""
    max_px_per_m: float = 14.0
    """Closest zoom, px per m."""
    margin_behind_m: float = 10.0
    """Road shown behind the last vehicle's rear, m."""
    margin_ahead_m: float = 45.0
    """Road shown ahead of the first vehicle's front, m."""
    shrink_per_step: float = 0.03
    """Fraction of the way to a smaller width taken per step (growth is immediate)."""
    lookahead_s: tuple[float, ...] = (1.0, 2.0, 3.0)
    """Look-ahead times of the drawn belief points, s."""
    min_gamma: float = 0.05
    """Lanes with a smaller belief weight are not drawn."""
    schema: str = "real world"
    """sumo-gui colour scheme (vehicles drawn as car shapes, grey roads with markings)."""
    plan_stride: int = 5
    """Every this many plan points is a vertex of the plan line (0.1 s at 50 Hz)."""

    update_every: int = 2
    """Camera and drawings are updated every this many steps (and on every frame), to keep the
    TraCI commands to sumo-gui few (module docstring: a hung sumo-gui)."""
    watchdog: bool = True
    """Kill a hung sumo-gui (only where the view's sumo-gui was started by us: run, replay)."""
    hang_timeout_s: float = 120.0
    """Wall time without a finished step after which sumo-gui counts as hung, s."""

    def __post_init__(self):
        if self.update_every < 1:
            raise ValueError(f"update_every: expected an integer >= 1, got {self.update_every!r}")
        if self.record_every < 1:
            raise ValueError(f"record_every: expected an integer >= 1, got {self.record_every!r}")

    def sumo_args(self) -> list[str]:
        """sumo-gui options for this view: the window size and position."""
        w, h = self.window_px
        return ["--window-size", f"{w},{h}", "--window-pos", "0,0"]


_HUNG = threading.Event()


def take_hang() -> bool:
    """Whether a watchdog killed a hung sumo-gui since the last call (and forget it)."""
    hung = _HUNG.is_set()
    _HUNG.clear()
    return hung


class _Watchdog:
    """Kills the sumo-gui behind ``api`` when :meth:`alive` has not been called for ``timeout_s``."""

    def __init__(self, api, timeout_s: float):
        self.process = getattr(api, "_process", None)  # traci.Connection keeps its sumo-gui Popen
        self.timeout_s = timeout_s
        self.last = time.monotonic()
        self.stop = threading.Event()
        if self.process is not None:
            threading.Thread(target=self._watch, daemon=True, name="cei-view-watchdog").start()

    def alive(self) -> None:
        self.last = time.monotonic()

    def _watch(self) -> None:
        while not self.stop.wait(1.0):
            if time.monotonic() - self.last > self.timeout_s and self.process.poll() is None:
                _HUNG.set()
                self.process.kill()
                return


def to_net(frame, xy_merge) -> np.ndarray:
    """Merge-frame points ``(..., 2)`` -> network coordinates: the frame's public mapping."""
    return frame.to_net(np.asarray(xy_merge, dtype=float))


def risk_level(risk: float, rho: float) -> int:
    """0: ``R <= 0.75 rho`` (within the planning bound), 1: ``<= rho``, 2: above (replan)."""
    return 0 if risk <= 0.75 * rho else 1 if risk <= rho else 2


def belief_bars(belief, lookahead_s, step_s: float, min_gamma: float):
    """``(t, lane, mu, sigma, gamma)`` of the belief points drawn: nearest plan point to each time."""
    n = len(belief.t_s)
    out = []
    for t in lookahead_s:
        i = int(round(t / step_s)) - 1
        if not 0 <= i < n:
            continue
        for lane in (0, 1):
            g = float(belief.gamma[i, lane])
            if g >= min_gamma:
                out.append((float(t), lane, float(belief.mu_m[i]), float(belief.sigma_m[i]), g))
    return out


def beliefs_of(driver) -> list:
    """The driver's last belief(s) as a list of :class:`~cei_sumo.model.belief.Belief`.

    A :class:`~cei_sumo.model.driver.CEIDriver` holds one; a
    :class:`~cei_sumo.model.multi.MultiCEIDriver` one per active slot.
    """
    b = getattr(driver, "last_belief", None)
    if b is None:
        return []
    if hasattr(b, "keys") and hasattr(b, "slot"):
        return [b.slot(k) for k, key in enumerate(b.keys) if key is not None]
    return [b]


def perceived_risk(driver) -> float:
    """``max(R_col, R_bound, R_cross)`` of the plan executed in the driver's last step."""
    row = driver.trace() if hasattr(driver, "trace") else {}
    parts = [row.get(k) for k in ("risk_collision", "risk_boundary", "risk_crossing")]
    parts = [float(p) for p in parts if p is not None and math.isfinite(float(p))]
    return max(parts) if parts else math.nan


class MergeView:
    """Drawings and camera of one sumo-gui view; see the module docstring.

    ``api`` is the bridge's backend (a ``traci`` connection); ``frame`` the merge frame;
    ``lane_width_m`` and ``vehicle`` (:class:`~cei_sumo.params.VehicleParams`) size the drawings.
    """

    def __init__(self, api, frame, options: ViewOptions = ViewOptions(), vehicle=None):
        from ..params import VehicleParams

        self.api = api
        self.frame = frame
        self.options = options
        self.vehicle = vehicle or VehicleParams()
        self.lane_width_m = float(frame.lane_width_m)
        self._shapes: dict[str, set[str]] = {}  # owner vehicle id -> polygon ids
        self._width_m: float | None = None
        self._zoom_times_width: float | None = None
        self.frames_requested = 0
        self._watchdog = None
        self._coloured: set[str] = set()
        self._style: dict[str, tuple] = {}
        if options.record_dir is not None:
            Path(options.record_dir).mkdir(parents=True, exist_ok=True)
        if options.watchdog:
            self._watchdog = _Watchdog(api, options.hang_timeout_s)

    # -- camera ------------------------------------------------------------------------------

    def _calibrate(self) -> float:
        """``zoom * visible width`` (a constant of sumo-gui's view), measured once."""
        if self._zoom_times_width is None:
            gui = self.api.gui
            (x0, _), (x1, _) = gui.getBoundary(VIEW_ID)
            self._zoom_times_width = float(gui.getZoom(VIEW_ID)) * abs(x1 - x0)
            along = self.frame.along_net
            gui.setSchema(VIEW_ID, self.options.schema)
            gui.setAngle(VIEW_ID, -math.degrees(math.atan2(along[1], along[0])))
        return self._zoom_times_width

    def follow(self, states) -> None:
        """Centre and zoom on the merge-frame states ``(x, y, ...)`` of the vehicles of interest."""
        if not self.options.follow or not states:
            return
        o, half = self.options, self.vehicle.length_m / 2
        xs = [float(s[0]) for s in states]
        ys = [float(s[1]) for s in states]
        lo = min(ys) - half - o.margin_behind_m
        hi = max(ys) + half + o.margin_ahead_m
        canvas_px = self.options.window_px[0] - CANVAS_MARGIN_PX
        wanted = float(np.clip(max(hi - lo, o.min_width_m), canvas_px / o.max_px_per_m, canvas_px / o.min_px_per_m))
        if self._width_m is None or wanted > self._width_m:
            self._width_m = wanted
        else:
            self._width_m += o.shrink_per_step * (wanted - self._width_m)
        centre = to_net(self.frame, [0.5 * (min(xs) + max(xs)), 0.5 * (lo + hi)])
        gui = self.api.gui
        k = self._calibrate()
        gui.setOffset(VIEW_ID, float(centre[0]), float(centre[1]))
        gui.setZoom(VIEW_ID, k / self._width_m)

    # -- drawing -----------------------------------------------------------------------------

    def _polyline(self, owner: str, name: str, xy_merge, rgba, width_m: float, fill: bool = False) -> None:
        pid = f"{PREFIX}{owner}:{name}"
        shape = [tuple(map(float, p)) for p in to_net(self.frame, xy_merge)]
        poly = self.api.polygon
        own = self._shapes.setdefault(owner, set())
        style = (tuple(rgba), float(width_m))
        if pid in own:
            poly.setShape(pid, shape)
            if self._style.get(pid) != style:  # as few TraCI commands as possible (module docstring)
                poly.setColor(pid, rgba)
                poly.setLineWidth(pid, width_m)
        else:
            poly.add(pid, shape, rgba, fill=fill, polygonType="cei-view", layer=LAYER + (0 if fill else 1),
                     lineWidth=width_m)
            own.add(pid)
        self._style[pid] = style

    def _keep_only(self, owner: str, names: set[str]) -> None:
        """Remove the owner's polygons not drawn this step (e.g. a belief lane now below min_gamma)."""
        own = self._shapes.get(owner, set())
        for pid in sorted(own - {f"{PREFIX}{owner}:{n}" for n in names}):
            self.api.polygon.remove(pid)
            own.discard(pid)
            self._style.pop(pid, None)

    def draw_driver(self, owner: str, role: str, state, driver, frame=None) -> None:
        """Plan, belief and risk gauge of one CEI driver (merge frame, its vehicle at ``state``).

        ``frame``: the merge area the driver is in (default: the view's own), mapped to the network.
        """
        own_frame, self.frame = self.frame, (frame if frame is not None else self.frame)
        try:
            self._draw_driver(owner, role, state, driver)
        finally:
            self.frame = own_frame

    def _draw_driver(self, owner: str, role: str, state, driver) -> None:
        drawn: set[str] = set()
        rgb = ROLE_COLOURS[role]
        plan = getattr(driver, "plan_states", None)
        pts = ()
        if plan is not None and len(plan) > 1:
            ahead = np.hypot(plan[:, 0] - state[0], plan[:, 1] - state[1]) > 0.5 * self.vehicle.length_m
            pts = plan[ahead, :2]
            pts = np.vstack([pts[::self.options.plan_stride], pts[-1:]])
            pts = pts + np.array([PLAN_OFFSET_M[role], 0.0])
        if plan is not None and len(pts) >= 2:
            emergency = bool(getattr(driver, "emergency_last", False))
            colour = (*EMERGENCY_COLOUR, 255) if emergency else (*PLAN_COLOURS[role], 255)
            self._polyline(owner, "plan", pts, colour, 0.6 if emergency else 0.3)
            drawn.add("plan")
        drawn |= self._draw_beliefs(owner, role, driver)
        risk = perceived_risk(driver)
        rho = getattr(getattr(driver, "params", None), "rho", None)
        if math.isfinite(risk) and rho is not None:
            drawn |= self.draw_risk(owner, role, state, risk, float(rho))
        self._keep_only(owner, drawn)

    def _draw_beliefs(self, owner: str, role: str, driver) -> set[str]:
        drawn = set()
        rgb = ROLE_COLOURS[role]
        side = 1.0 if role == "merge" else -1.0  # right (+x) half of a lane for the merging driver
        beliefs = beliefs_of(driver)
        if not beliefs:  # not a CEI driver (keep-lane, SUMO-driven) or before its first step
            return drawn
        lw, step_s = self.lane_width_m, float(driver.step_s)
        for k, belief in enumerate(beliefs):
            for t, lane, mu, sigma, g in belief_bars(belief, self.options.lookahead_s, step_s, self.options.min_gamma):
                xc = lane * lw + side * 0.22 * lw
                half_w, half_l = 0.17 * lw, max(sigma, 0.5)
                bar = [(xc - half_w, mu - half_l), (xc + half_w, mu - half_l), (xc + half_w, mu + half_l),
                       (xc - half_w, mu + half_l)]
                name = f"belief{k}:{t:g}:{lane}"
                self._polyline(owner, name, bar, (*rgb, int(50 + 150 * g)), 0.0, fill=True)
                tick = [(xc - 1.5 * half_w, mu), (xc + 1.5 * half_w, mu)]
                self._polyline(owner, name + ":mu", tick, (*[int(0.6 * c) for c in rgb], 255), 0.25)
                drawn |= {name, name + ":mu"}
        return drawn

    def draw_risk(self, owner: str, role: str, state, risk: float, rho: float) -> set[str]:
        """The risk gauge of one vehicle (module docstring); returns the names drawn."""
        x, y = float(state[0]), float(state[1])
        side = 1.0 if role == "merge" else -1.0
        xg = x + side * (0.5 * self.vehicle.width_m + 1.0)
        length = 1.2 * self.vehicle.length_m  # stands for 1.5 rho
        y0 = y - 0.5 * length
        half = 0.45

        def box(y_a, y_b):
            return [(xg - half, y_a), (xg + half, y_a), (xg + half, y_b), (xg - half, y_b), (xg - half, y_a)]

        fill = min(max(risk / rho, 0.0), 1.5) / 1.5 * length
        self._polyline(owner, "risk:fill", box(y0, y0 + max(fill, 0.05))[:4],
                       (*RISK_COLOURS[risk_level(risk, rho)], 255), 0.0, fill=True)
        self._polyline(owner, "risk:box", box(y0, y0 + length), (60, 60, 60, 255), 0.08)
        y_rho = y0 + length / 1.5
        self._polyline(owner, "risk:rho", [(xg - 1.5 * half, y_rho), (xg + 1.5 * half, y_rho)], (0, 0, 0, 255), 0.2)
        return {"risk:fill", "risk:box", "risk:rho"}

    def forget(self, owner: str) -> None:
        """Remove everything drawn for one vehicle (it left or was handed back)."""
        existing = set(self.api.polygon.getIDList())
        for pid in sorted(self._shapes.pop(owner, set())):
            self._style.pop(pid, None)
            if pid in existing:
                self.api.polygon.remove(pid)

    def show(self, step: int, vehicles, record: bool = True) -> None:
        """One step of a run: follow ``vehicles`` ``[(id, role, state, driver)]``, draw, record.

        ``vehicles`` are those in SUMO now (drawings of any other are removed); each gets its role
        colour if it has another (a SUMO-driven baseline vehicle). ``record=False``: no frame (the
        run passes it once a vehicle has left the network, so that every frame shows both).
        Call after the vehicles are placed for the coming simulation step.
        """
        if not self.due(step, record):
            return
        present = {vid for vid, _, _, _ in vehicles}
        for owner in sorted(set(self._shapes) - present):
            self.forget(owner)
        self.follow([state for _, _, state, _ in vehicles])
        for vid, role, state, driver in vehicles:
            self._colour(vid, role)
            self.draw_driver(vid, role, state, driver)
        if record:
            self.after_place(step)

    def due(self, step: int, record: bool = True) -> bool:
        """Whether the camera and drawings are updated at ``step`` (``update_every``, every frame).

        Also tells the watchdog that sumo-gui is alive: call once per step.
        """
        if self._watchdog is not None:
            self._watchdog.alive()
        o = self.options
        frame = record and o.record_dir is not None and step % o.record_every == 0
        return frame or step % o.update_every == 0

    def _colour(self, vid: str, role: str) -> None:
        if vid in self._coloured:
            return
        rgba = (*ROLE_COLOURS[role], 255)
        veh = self.api.vehicle
        if vid in veh.getIDList():
            if tuple(veh.getColor(vid)) != rgba:
                veh.setColor(vid, rgba)
            self._coloured.add(vid)

    # -- frames and lifecycle ----------------------------------------------------------------

    def after_place(self, step: int) -> None:
        """Ask for a frame of the coming simulation step when ``step`` is a recording step."""
        o = self.options
        if self._watchdog is not None:
            self._watchdog.alive()
        if o.record_dir is None or step % o.record_every:
            return
        self.api.gui.screenshot(VIEW_ID, str(Path(o.record_dir) / f"frame_{step:06d}.png"))
        self.frames_requested += 1

    def close(self) -> None:
        """Remove every drawing this view made (and stop the watchdog)."""
        if self._watchdog is not None:
            self._watchdog.stop.set()
        for owner in list(self._shapes):
            self.forget(owner)

    def owners(self) -> list[str]:
        """Vehicle ids that have drawings now."""
        return sorted(self._shapes)

    def drawn_ids(self) -> list[str]:
        """Ids of the polygons this view holds now."""
        return sorted(pid for own in self._shapes.values() for pid in own)
